"""The lattice's pole fans made even on the surface: the map's twist of the columns at each pole undone.

Next to its poles a lat-long lattice is a fan of ``cols`` triangles (128) with an apex angle of
360/128 = 2.8 degrees: the smallest angle of the unfitted lattice, just over the refinement issue's
2-degree rule. The spherical map is not conformal after its density equalisation; where it stretches
the surface around a pole more one way than another (an arm's tip, the bottom of a vase, a head), the
fan's apex angles on the surface spread around 2.8 degrees, and many fall under 2 (the six-armed jack
of ``benchmarks/bench_refine_synthetic.py``: 107 of its 196 triangles under 2 degrees were in its two
fans, apex angles 0.05-29 degrees).

:func:`even_pole_caps` measures the first ring's azimuths around the pole on the surface (in the plane
of best fit through it) against their azimuths on the sphere, and moves the columns on the sphere
(their azimuths only: every ring keeps its latitude, so the rows keep their heights) so that on the
surface every apex angle is at least ``MIN_APEX_DEG``: the small ones are raised to it and the others
shrunk in proportion to what they have over it (the least change that does it). The first
``FULL_RINGS`` rings take all of the correction, the next ``FADE_RINGS`` less and less (at 64 rows;
:func:`cap_extent`). A pole whose fan
folds on the surface, whose correction would fold the grid on the sphere, or that ``accept`` refuses
(:func:`morph.refine.refine_spherical`: no more triangles facing away from their corners' faces, fewer
under 2 degrees, no more uncovered than a layout pull may leave) at the whole correction, nor at half or
a quarter of it (``STRENGTHS``), is left as it was. The jack's
triangles under 2 degrees after the flip repair: 196 -> 63 (share at least 2 degrees 0.988 -> 0.996);
the Vase's flipped: 0 in 4 of 5 turns of its frame (was 1 of 5, ``benchmarks/bench_refine_spread.py``).
"""

from __future__ import annotations

import numpy as np

from .spherical import sphere_flips

#: rings that take all of the correction, and rings over which it then fades out, at 64 rows (in
#: proportion at others; jack: 6 and 10 left 156 triangles under 2 degrees after the repair, 3 and 12
#: left 232, 10 and 16 left 44; 16 and 24 folded)
FULL_RINGS = 10
FADE_RINGS = 16


def cap_extent(rows: int) -> tuple[int, int]:
    """``(full, fade)`` rings for a lattice of ``rows`` rings: ``FULL_RINGS`` and ``FADE_RINGS`` at 64
    rows, in proportion at others, the two caps never meeting."""
    full = max(1, round(FULL_RINGS * rows / 64))
    fade = max(1, round(FADE_RINGS * rows / 64))
    over = full + fade - rows // 2
    if over > 0:
        fade = max(0, fade - over)
        full = min(full, rows // 2 - fade)
    return full, fade


#: the fan's apex angles on the surface are lifted to at least this (the unfitted lattice's 2.8 degrees
#: less what the surface's tilt within a fan triangle takes)
MIN_APEX_DEG = 2.4
#: shares of the correction tried, in order, until ``accept`` takes one (Triceratops' north fan, apex
#: angles 0.15-13 degrees on the surface: the whole correction left 4.5% more of the area uncovered, a
#: quarter of it was taken; its flipped triangles 1 -> 0, and 0 in all 5 turns of its frame instead of 4)
STRENGTHS = (1.0, 0.5, 0.25)


def _tangent(p: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An orthonormal basis of the plane at right angles to the unit ``p``, the first axis toward ``ref``."""
    e1 = ref - np.dot(ref, p) * p
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(p, e1)


def _log(x: np.ndarray, p: np.ndarray, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
    """Directions ``x (k, 3)`` in the azimuthal equidistant coordinates ``(k, 2)`` around ``p``."""
    angle = np.arccos(np.clip(x @ p, -1.0, 1.0))
    d = x - np.outer(x @ p, p)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    return angle[:, None] * np.stack([d @ e1, d @ e2], axis=1)


def _exp(c: np.ndarray, p: np.ndarray, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
    """The inverse of :func:`_log`."""
    angle = np.linalg.norm(c, axis=1)
    d = (c[:, :1] * e1 + c[:, 1:] * e2) / np.maximum(angle, 1e-300)[:, None]
    return np.cos(angle)[:, None] * p + np.sin(angle)[:, None] * d


def cap_rings(rows: int, cols: int, north: bool, count: int) -> list[np.ndarray]:
    """The point indices of the first ``count`` rings from the north (or south) pole, nearest first."""
    rings = range(count) if north else range(rows - 1, rows - 1 - count, -1)
    return [r * cols + np.arange(cols) for r in rings if 0 <= r < rows]


def _increasing(a: np.ndarray) -> np.ndarray:
    """Unwrapped azimuths, turned to increase with the column where they decrease."""
    a = np.unwrap(a)
    return a if a[-1] >= a[0] else -a


def surface_azimuths(positions: np.ndarray, pole: int, ring: np.ndarray) -> np.ndarray:
    """The azimuths ``(cols,)`` of the ring's points around the pole on the surface (in the plane of
    best fit through them), unwrapped, increasing with the column where the fan does not fold."""
    y = positions[ring] - positions[pole]
    _, _, vt = np.linalg.svd(y - y.mean(axis=0), full_matrices=False)
    return _increasing(np.arctan2(y @ vt[1], y @ vt[0]))


def even_apex_angles(apex: np.ndarray, floor: float) -> np.ndarray:
    """Apex angles ``(cols,)`` summing to 2 pi, each at least ``floor``: the small ones raised to it, the
    others shrunk in proportion to their excess over it."""
    apex = apex * (2 * np.pi / apex.sum())
    low = apex < floor
    need = (floor - apex[low]).sum()
    if need <= 0:
        return apex
    excess = np.maximum(apex - floor, 0.0)
    return np.where(low, floor, apex - excess * (need / excess.sum()))


def even_pole_caps(q: np.ndarray, positions: np.ndarray, rows: int, cols: int, faces: np.ndarray,
                   accept=None) -> tuple[np.ndarray, dict]:
    """The directions ``q (n, 3)`` with each pole cap corrected (module doc) where ``accept(trial)``
    (None: always) takes it, given the lattice's placement ``positions``; and per pole
    ``{"apex_deg": the smallest and largest apex angle on the surface before, "applied": the share of the
    correction made (``STRENGTHS``; 0 where none)}``."""
    out = q.copy()
    stats = {}
    floor = np.radians(MIN_APEX_DEG)
    full, fade = cap_extent(rows)
    for name, pole, north in (("north", rows * cols, True), ("south", rows * cols + 1, False)):
        rings = cap_rings(rows, cols, north, full + fade)
        p = q[pole]
        e1, e2 = _tangent(p, q[rings[0][0]])
        first = _log(q[rings[0]], p, e1, e2)
        raw = np.unwrap(np.arctan2(first[:, 1], first[:, 0]))
        sign = 1.0 if raw[-1] >= raw[0] else -1.0        # the columns' sense of turning on the sphere
        sphere_az = sign * raw
        surf_az = surface_azimuths(positions, pole, rings[0])
        apex = np.diff(np.r_[surf_az, surf_az[0] + 2 * np.pi])
        stats[name] = {"apex_deg": [float(np.degrees(apex.min())), float(np.degrees(apex.max()))], "applied": 0.0}
        if (apex <= 0).any() or (np.degrees(apex) >= MIN_APEX_DEG).all():
            continue   # the fan folds on the surface, or is even enough: left as it is
        # the sphere azimuths whose surface azimuths give those apex angles (the measured map, inverted
        # piecewise linearly), as a turn of each column
        target = surf_az[0] + np.r_[0.0, np.cumsum(even_apex_angles(apex, floor)[:-1])]
        wanted = np.interp(target, np.r_[surf_az, surf_az[0] + 2 * np.pi], np.r_[sphere_az, sphere_az[0] + 2 * np.pi])
        turn = sign * (wanted - sphere_az)
        # each ring's polar coordinates around the pole, and its share of the turn (fading out)
        logs = [_log(q[ids], p, e1, e2) for ids in rings]
        polar = [(np.linalg.norm(c, axis=1), np.arctan2(c[:, 1], c[:, 0])) for c in logs]
        fading = [float(np.clip(1.0 - (k - full + 1) / (fade + 1), 0.0, 1.0)) for k in range(len(rings))]
        for strength in STRENGTHS:
            trial = out.copy()
            for ids, (r, az0), w in zip(rings, polar, fading):
                az = az0 + strength * w * turn
                trial[ids] = _exp(np.stack([r * np.cos(az), r * np.sin(az)], axis=1), p, e1, e2)
            if not sphere_flips(trial, faces).any() and (accept is None or accept(trial)):
                out = trial
                stats[name]["applied"] = strength
                break
    return out, stats
