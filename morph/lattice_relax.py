"""Evening out the lattice on the source after the spherical map has placed it.

The map's density equalisation works on the source's own triangles, and where a flipper or a foot is
squeezed into tiny triangles of the sphere it stalls: a few of them bound its step. The lattice itself
has no such triangles. :func:`relax_density` therefore works on the lattice's grid. Each lattice
triangle's area on the source, times the map's curvature density there, is compared with its share in
the unfitted lattice (its area on the unit sphere); the log of that excess, less its median, is what
is wrong. Each point moves on the sphere toward the centres of its triangles that are too big and away
from those that are too small, in proportion to the excess (a Lloyd-like step: a triangle shrinks as a
corner moves toward its centre, so big triangles give points to where the map left too few). The moves
are averaged with the grid neighbours' so that neighbours move together and triangles keep their shape.
Every point is placed through the map again, so it stays exactly on the source; a point whose move
would fold the grid on the sphere, or leave one of its triangles with an angle under 2 degrees that had
none, stays where it was. The step depends only on ratios of areas and on the grid, so it turns and
scales with the source. The refinement also runs it on a small region: the few rings around the
triangles the flip repair leaves flipped (:func:`morph.refine._repair`); only moving points are placed
again.
"""

from __future__ import annotations

import numpy as np

from .report import min_angles
from .lattice import faces_touching
from .spherical import adjacency, corner_sum, face_areas, gather, normalise, scatter_sum, sphere_flips


#: share of the way toward a triangle's centre per unit of log excess
STEP = 0.5
#: log excess beyond this counts as this (one bad triangle moves a point at most this far)
MAX_EXCESS = 1.0
#: the moves are averaged with the grid neighbours' this many times (neighbours move together, so
#: triangles keep their shape)
MOVE_SMOOTHING = 2
#: a move that leaves a face with a smaller angle than this (degrees) is not made
HOLD_MIN_ANGLE_DEG = 2.0
#: relaxation steps (each places the lattice through the map once)
ITERATIONS = 30


def relax_density(q: np.ndarray, placed: tuple, faces: np.ndarray, place, density, movable: np.ndarray,
                  reference: np.ndarray, iterations: int = ITERATIONS) -> tuple[np.ndarray, tuple, dict]:
    """Module doc. ``q (n, 3)``: the lattice's directions on the map's sphere; ``placed``: ``place(q)``
    (positions, source face, barycentrics); ``density(placed) -> (n,)``: the wanted density of points at
    each placed point (relative); ``movable``: points that may move; ``reference (n, 3)``: the unfitted
    lattice on the unit sphere, whose triangle areas are the shares wanted. Returns the new
    directions, their placement and ``{"iterations", "log_excess_spread", "held"}`` (5-95% spread of
    the log excess at the start and at the end; points held back, all iterations)."""
    n = len(q)
    q = q.copy()
    placed = tuple(x.copy() for x in placed)
    target = face_areas(reference, faces)
    deg = np.bincount(faces.ravel(), minlength=n).astype(np.float64)
    adj = adjacency(faces, n)
    thin = min_angles(placed[0], faces) < HOLD_MIN_ANGLE_DEG
    spreads, held = [], 0
    for it in range(iterations + 1):
        d = density(placed)[faces]
        dens = (d[:, 0] + d[:, 1] + d[:, 2]) / 3     # (the sums of .mean(axis=1), faster)
        excess = np.log(np.maximum(face_areas(placed[0], faces), 1e-300) * dens / np.maximum(target, 1e-300))
        excess -= np.median(excess)
        lo, hi = np.percentile(excess, [5, 95])
        spreads.append(float(hi - lo))
        if it == iterations:
            break
        mean_at = np.bincount(faces.ravel(), weights=np.repeat(excess, 3), minlength=n) / np.maximum(deg, 1)
        centre = normalise(corner_sum(gather(q, faces)) / 3)
        pull = []
        for k in range(3):
            v = faces[:, k]
            w = np.clip(excess - mean_at[v], -MAX_EXCESS, MAX_EXCESS)
            pull.append(w[:, None] * (centre - gather(q, v)))
        move = scatter_sum(faces.T.ravel(), np.concatenate(pull), n)     # (corner 0 of every face first, ...)
        move *= (STEP / np.maximum(deg, 1))[:, None]
        for _ in range(MOVE_SMOOTHING):
            move[~movable] = 0
            move = 0.5 * move + 0.5 * (adj @ move)
        move[~movable] = 0
        changed = np.flatnonzero(np.any(move != 0, axis=1))
        trial = q.copy()            # only the points that move are placed again
        trial[changed] = normalise(gather(q, changed) + gather(move, changed))
        new = tuple(x.copy() for x in placed)
        if len(changed):
            for a, b in zip(new, place(gather(trial, changed))):
                a[changed] = b
        free = np.zeros(n, dtype=bool)
        free[changed] = True
        before = thin.copy()
        while len(changed):   # points whose move folds the grid or collapses a face stay where they were
            touched = faces_touching(faces, changed, n)
            thin[touched] = min_angles(new[0], faces[touched]) < HOLD_MIN_ANGLE_DEG
            worse = (thin[touched] & ~before[touched]) | sphere_flips(trial, faces[touched])
            back = np.zeros(n, dtype=bool)
            back[faces[touched[worse]].ravel()] = True
            back &= free
            changed = np.flatnonzero(back)
            held += len(changed)
            trial[back] = q[back]
            for a, b in zip(new, placed):
                a[back] = b[back]
            free &= ~back
        q, placed = trial, new
    return q, placed, {"iterations": iterations, "log_excess_spread": [spreads[0], spreads[-1]], "held": held}
