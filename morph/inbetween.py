"""Untangled in-between lattices: where the linear blend of two fitted lattices crumples, a small
correction, zero at both keyframes, keeps every in-between triangle facing the way it is shaded.

Two fitted lattices share one topology, but corresponding triangles can sit very differently on the two
models (duck -> triceratops: half of them turn by more than 60 degrees, 1% by more than 170; some
turn in their own plane, as where the two fits wind a pole's fan differently). Their linear blend then
folds locally: 316 of the pair's 16384 triangles face against their shading normals in some
in-between frame and at neither end (``benchmarks/bench_morph_quality.py``). Interpolating each
triangle's rotation instead (Poisson / as-rigid-as-possible shape interpolation, Xu et al. 2005;
Alexa et al. 2000) was measured and is worse here (236 such triangles, folds 115 -> 142): with
rotations near 180 degrees the neighbouring triangles pick inconsistent arcs.

So the blend stays linear and gets a correction, solved once per segment at a set of part times and
interpolated linearly between them (two small products per frame, on the rows that ever move). At a
sample time the blend is checked with the renderer's own rule (a triangle is flipped when its geometric
normal points against the mean of its corners' shading normals, those of ``[timeline] normals =
"blend"``) and repaired where it fails:

* a triangle that agrees with the lattice's own vertex normals but not with the blended source normals
  (near a keyframe, where shading still follows the source) gets its corners' shading turned fully to
  the lattice's own normals (a per-vertex weight that raises the ``sin^2(pi t)`` blend);
* a triangle that folds against the lattice's own normals (a crumple of the geometry) has its three
  corners moved by the least that unfolds it: its signed area along its corners' shading normal is
  a quadratic in the corners, and each step projects the corners onto the bound ``2 x area >= MARGIN x
  mean squared edge`` along its gradient (the constraint projection of position-based dynamics,
  Mueller et al. 2007), a corner shared by several crumples taking the mean of their steps.

Samples are marched from each keyframe toward the middle, each starting from its neighbour's
correction, so that consecutive corrections are alike and their linear blend is itself untangled; an
interval whose quarter points still fail gets its midpoint solved too (a few rounds). Only the rows
that some sample moves or re-shades are kept, and a segment whose plain blend flips nothing at the
probe times has no path at all, so it costs nothing per frame.

The crumples were first smoothed instead (their corners and up to two rings around them moved toward
their neighbours' mean until unfolded). That untangled the same frames but moved 1659 points by up
to 4.4% of the diagonal, and since a large correction must still be gone by the keyframe, it added up
to 3.9% of the diagonal to a point's motion from one frame to the next (frame 23 of 25), twice the plain
blend's own largest step (1.9%); smoothing that correction in time left 55-66 triangles flipped. The
projection moves 848 points by at most 1.06% and adds at most 1.18% per frame (at frame 14, where the
two marches meet), below the plain blend's own step; triangles folded against both ends' orientations
fell from 115 (plain) to 94 where smoothing had raised them to 265, and the triangles around the
moved points are no thinner than in the plain blend (over the 23 frames, 4.45% of them have a minimum
angle under 2 degrees, against 4.46%). The
triceratops -> LeePerrySmith segment of the demo, which smoothing left at 14 flipped triangles over
47 frames (9 samples unsolved), goes to 0.

The interpolated correction is not guaranteed between the checked times: duck -> triceratops leaves
26 triangles flipped at 36 of 799 evenly spaced times (the benchmark's sweep). So each frame is checked at its own time
(:meth:`InbetweenPath.exact`, about 3 ms for a 64x128 lattice, against 0.1 ms for the
interpolation itself) and, where it fails, repaired there, starting from the interpolated correction:
none of the 799 times is left flipped. The repair depends only on the time and the path, never on
which frames came before, so render nodes given different frame ranges agree.

Measured on duck -> triceratops (``benchmarks/bench_morph_quality.py``, its 23 in-between frames):
triangles flipped against their shading at neither end 316 -> 0; crumples (triangles facing against
the in-between lattice's own vertex normals, at neither end) 250 -> 31; solved in about 3 s.

Faces flipped at either keyframe are the fit's own (the keyframes show the originals): they may stay
flipped where the plain blend flips them too, but the correction must not flip them anywhere else (it
did, for 11 of the triceratops' 140, seen as a dark patch on a foot, before this rule). Positions are
in the part's local coordinates; the rule is the same in any frame.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .atomic import atomic_write
from .shading import VertexNormals, shading_normals
from .spherical import adjacency, cross, dilate, normalise

SAMPLES = 32            #: uniform part times per segment (before refinement)
ROUNDS = 8              #: rounds of midpoint refinement
MAX_REFINED = 3 * SAMPLES   #: most samples the refinement adds
MIN_STEP = 1.0 / 1024   #: shortest interval refined
CHECKS = (0.25, 0.5, 0.75)   #: where in each interval the blended correction is checked
ITERATIONS = 60         #: repair iterations per sample
PROJECTIONS = 4         #: projection steps on the crumpled triangles per repair iteration
MARGIN = 0.05           #: how far a crumple is unfolded: twice its area >= MARGIN x its mean squared edge
SHADE_RING = 1          #: rings around a shading mismatch whose weight is raised
MAX_SHARE = 0.05        #: beyond this share of triangles flipped by the plain blend, no correction
CACHE_VERSION = 2       #: of the cached corrections' files (:func:`cached_path`)


def _bracket(times, t: float) -> tuple[int, float]:
    """The interval ``j`` of the sorted sample ``times`` that holds ``t``, and ``t``'s share of it."""
    j = min(max(int(np.searchsorted(times, t, side="right")) - 1, 0), len(times) - 2)
    return j, (t - times[j]) / (times[j + 1] - times[j])


@dataclass(frozen=True)
class InbetweenPath:
    """The correction of one segment: at part times ``times`` (0 ... 1), the offsets of lattice rows
    ``rows`` (``(len(times), len(rows), 3)``) and their shading weights toward the lattice's own normals
    (``(len(times), len(rows))``); both zero at 0 and 1."""

    rows: np.ndarray
    times: np.ndarray
    offsets: np.ndarray
    weights: np.ndarray
    stats: dict
    repair: "_Repair | None" = field(default=None, repr=False)

    def exact(self, t: float):
        """Rows, offsets and weights at part time ``t``, checked: where the interpolated correction
        still leaves a triangle flipped at ``t`` (between the checked times), the blend is repaired at
        ``t`` itself, starting from it. The result depends on ``t`` and the path only, so any frame
        comes out the same whichever frames a render node was given before."""
        d, w = self.at(t)
        if self.repair is None or not len(self.rows):
            return self.rows, d, w
        n = len(self.repair.blend.a)
        full_d, full_w = np.zeros((n, 3)), np.zeros(n)
        full_d[self.rows], full_w[self.rows] = d, w
        if not self.repair.failing(self.repair.blend.lerp(t) + full_d, t, full_w, folds=False)[0].any():
            return self.rows, d, w
        full_d, full_w, _ = self.repair.solve(t, full_d, full_w)
        rows = np.flatnonzero((full_d != 0).any(axis=1) | (full_w > 0))
        return rows, full_d[rows], full_w[rows]

    def at(self, t: float):
        """Offsets and weights of ``rows`` at part time ``t`` (linear between the samples; arrays reused
        from call to call)."""
        j, s = _bracket(self.times, t)
        d, w = self._out
        np.subtract(self.offsets[j + 1], self.offsets[j], out=d)
        d *= s
        d += self.offsets[j]
        np.subtract(self.weights[j + 1], self.weights[j], out=w)
        w *= s
        w += self.weights[j]
        return d, w

    @property
    def _out(self):
        out = self.__dict__.get("_buffers")
        if out is None:
            out = (np.empty(self.offsets.shape[1:]), np.empty(self.weights.shape[1:]))
            object.__setattr__(self, "_buffers", out)
        return out


class _Blend:
    """The renderer's flipped rule on (a sub-mesh of) the blend of lattices ``a`` and ``b``."""

    def __init__(self, faces, a, b, na, nb):
        self.faces, self.a, self.b = faces, a, b
        self.na, self.nb = np.asarray(na, float), np.asarray(nb, float)
        self.normals = VertexNormals(faces, len(a))

    def lerp(self, t):
        return (1.0 - t) * self.a + t * self.b

    def end_flips(self):
        """The faces flipped at either keyframe (shaded by its own normals there)."""
        return self.tests(self.a, 0.0, folds=False)[0] | self.tests(self.b, 1.0, folds=False)[0]

    def shading(self, p, t, w=None):
        """Per face its geometric normal (twice its area); per vertex the lattice's own normal and the
        shading normal at ``t`` (the source normals' blend, turned toward the own normals by
        ``sin^2(pi t)`` or the weights ``w`` where higher)."""
        g, own = self.normals(p)
        return g, own, shading_normals(normalise((1.0 - t) * self.na + t * self.nb), own, t, w)

    def tests(self, p, t, w=None, folds=True):
        """Per face: flipped against the shading normals, and (``folds``) folded against the lattice's
        own vertex normals."""
        f0, f1, f2 = self.normals.corners
        g, own, shade = self.shading(p, t, w)
        flipped = np.einsum("ij,ij->i", g, shade[f0] + shade[f1] + shade[f2]) < 0
        if not folds:
            return flipped, None
        return flipped, np.einsum("ij,ij->i", g, own[f0] + own[f1] + own[f2]) < 0


class _Repair:
    """The repair of one blend at one time (module doc), and its test."""

    def __init__(self, blend: _Blend, ends: np.ndarray):
        self.blend, self.ends = blend, ends
        self.adj = adjacency(blend.faces, len(blend.a))
        # the plain blend's test of the faces flipped at an end needs only the faces around their corners
        faces, n = blend.faces, len(blend.a)
        corner = np.zeros(n, bool)
        corner[faces[ends].ravel()] = True
        around = corner[faces].any(axis=1)
        used = np.unique(faces[around])
        index = np.full(n, -1)
        index[used] = np.arange(len(used))
        self._end_blend = _Blend(index[faces[around]], blend.a[used], blend.b[used], blend.na[used], blend.nb[used])
        self._end_faces = np.flatnonzero(ends[around])      # the end faces among those around
        self._end_index = np.flatnonzero(ends)

    def allowed(self, t):
        """The faces that may be flipped at ``t``: those flipped at either end that the plain blend
        flips at ``t`` too (the correction must not flip the others)."""
        out = np.zeros(len(self.ends), bool)
        if len(self._end_index):
            sub = self._end_blend
            out[self._end_index] = sub.tests(sub.lerp(t), t, folds=False)[0][self._end_faces]
        return out

    def failing(self, p, t, w, folds=True, allowed=None):
        """Per face: flipped against the shading (and not ``allowed``, by default :meth:`allowed`);
        folded against the own normals."""
        flipped, folded = self.blend.tests(p, t, w, folds)
        if allowed is None:         # the plain blend's test only where a face flipped at an end is flipped
            allowed = self.allowed(t) if (flipped & self.ends).any() else np.zeros_like(self.ends)
        return flipped & ~allowed, folded

    def solve(self, t, d, w):
        """Offsets and weights (whole lattice) that repair the blend at ``t``, from ``d`` and ``w``; and the
        number of faces still failing."""
        faces, n = self.blend.faces, len(self.blend.a)
        p = self.blend.lerp(t) + d
        w = w.copy()
        allowed = self.allowed(t)
        best = None
        for _ in range(ITERATIONS):
            bad, folded = self.failing(p, t, w, allowed=allowed)
            count = int(bad.sum())
            if best is None or count < best[0]:
                best = (count, p.copy(), w.copy())
            if count == 0:
                break
            shading = bad & ~folded
            if shading.any():
                m = np.zeros(n, bool)
                m[faces[shading].ravel()] = True
                w[dilate(self.adj, m, SHADE_RING)] = 1.0
            crumple = bad & folded
            if crumple.any():
                self._unfold(p, faces[crumple], self.blend.shading(p, t, w)[2])
        count, p, w = best
        return p - self.blend.lerp(t), w, count

    @staticmethod
    def _unfold(p, f, shade):
        """Moves the corners of the crumpled faces ``f`` (in place) by the least that turns each face to
        its corners' shading normal ``shade``: twice its area along that normal at least ``MARGIN`` times
        its mean squared edge (a linearised projection onto that bound, corners shared by several faces
        moving by the mean of their steps, ``PROJECTIONS`` times)."""
        n = len(p)
        normal = normalise(shade[f[:, 0]] + shade[f[:, 1]] + shade[f[:, 2]])
        count = np.bincount(f.ravel(), minlength=n)[:, None]
        moved = count[:, 0] > 0
        for _ in range(PROJECTIONS):
            p0, p1, p2 = p[f[:, 0]], p[f[:, 1]], p[f[:, 2]]
            e0, e1, e2 = p2 - p1, p0 - p2, p1 - p0       # the edge opposite each corner
            along = np.einsum("ij,ij->i", cross(e2, -e1), normal)
            edges = np.einsum("ij,ij->i", e0, e0) + np.einsum("ij,ij->i", e1, e1) + np.einsum("ij,ij->i", e2, e2)
            bound = MARGIN * edges / 3.0
            grads = [cross(normal, e) for e in (e0, e1, e2)]   # d(along)/d(corner k)
            lengths = [np.einsum("ij,ij->i", q, q) for q in grads]
            step = np.where(along < bound, (bound - along) / np.maximum(sum(lengths), 1e-300), 0.0)
            # no corner moves by more than twice the mean edge in one step (a face standing along its
            # normal has next to no gradient)
            reach = step * np.sqrt(np.maximum.reduce(lengths))
            capped = reach > 2.0 * np.sqrt(edges / 3.0)
            step[capped] *= 2.0 * np.sqrt(edges[capped] / 3.0) / reach[capped]
            step = step[:, None]
            total = np.zeros((n, 3))
            for k in range(3):
                for axis in range(3):
                    total[:, axis] += np.bincount(f[:, k], weights=step[:, 0] * grads[k][:, axis], minlength=n)
            p[moved] += total[moved] / count[moved]


def untangle_path(faces, a, b, na, nb) -> InbetweenPath | None:
    """The correction of the segment from lattice ``a`` (normals ``na``) to ``b`` (``nb``); ``None``
    where the plain blend flips nothing at the probe times (``2 * SAMPLES - 1`` of them); a path with no
    rows and ``stats["skipped"]`` where it flips more than ``MAX_SHARE`` of the triangles (lattices that
    crumple that much are the fit's problem, and repairing them here would rework most of the lattice)."""
    t0 = time.perf_counter()
    faces = np.asarray(faces)
    whole = _Blend(faces, a, b, na, nb)
    ends = whole.end_flips()
    hot = np.zeros(len(faces), bool)
    for t in np.linspace(0.0, 1.0, 2 * SAMPLES + 1)[1:-1]:
        hot |= whole.tests(whole.lerp(t), t, folds=False)[0] & ~ends
    if not hot.any():
        return None
    if hot.mean() > MAX_SHARE:      # the lattices themselves crumple: beyond a local repair
        none = np.zeros(0, int)
        return InbetweenPath(none, np.array([0.0, 1.0]), np.zeros((2, 0, 3)), np.zeros((2, 0)),
                             {"flipped_faces": int(hot.sum()), "skipped": f"over {MAX_SHARE:.0%} of the triangles",
                              "time_ms": round(1e3 * (time.perf_counter() - t0), 1)})
    repair = _Repair(whole, ends)
    failing, solve, n = repair.failing, repair.solve, len(a)

    zero_d, zero_w = np.zeros((n, 3)), np.zeros(n)
    state = {0.0: (zero_d, zero_w), 1.0: (zero_d, zero_w)}
    grid = np.linspace(0.0, 1.0, SAMPLES + 1)
    half = SAMPLES // 2
    left, unsolved = 0, set()      # samples the repair could not untangle: no use refining next to them
    for k, prev in [(k, k - 1) for k in range(1, half + 1)] + [(k, k + 1) for k in range(SAMPLES - 1, half, -1)]:
        d, w, c = solve(float(grid[k]), *state[float(grid[prev])])
        state[float(grid[k])] = (d, w)
        left += c
        if c:
            unsolved.add(float(grid[k]))

    def interpolated(t, times):
        j, s = _bracket(times, t)
        (d0, w0), (d1, w1) = state[times[j]], state[times[j + 1]]
        return (1.0 - s) * d0 + s * d1, (1.0 - s) * w0 + s * w1

    refined, verified = 0, set()
    for _ in range(ROUNDS):
        times = sorted(state)
        new = {}
        for lo, hi in zip(times[:-1], times[1:]):
            if (lo, hi) in verified or hi - lo < 2 * MIN_STEP or lo in unsolved or hi in unsolved:
                continue
            if refined + len(new) >= MAX_REFINED:
                break
            for q in CHECKS:
                t = lo + q * (hi - lo)
                d, w = interpolated(t, times)
                if failing(whole.lerp(t) + d, t, w, folds=False)[0].any():
                    mid = 0.5 * (lo + hi)
                    d, w, c = solve(mid, *interpolated(mid, times))
                    new[mid] = (d, w)
                    if c:
                        unsolved.add(mid)
                    break
            else:
                verified.add((lo, hi))
        if not new:
            break
        state.update(new)
        refined += len(new)
    times = np.array(sorted(state))
    offsets = np.array([state[t][0] for t in times])
    weights = np.array([state[t][1] for t in times])
    moving = (np.abs(offsets).max(axis=(0, 2)) > 0) | (weights.max(axis=0) > 0)
    diag = float(np.linalg.norm(np.vstack([a, b]).max(axis=0) - np.vstack([a, b]).min(axis=0)))
    stats = {"flipped_faces": int(hot.sum()), "rows": int(moving.sum()), "samples": len(times), "refined": refined,
             "left_at_samples": left, "unsolved_samples": len(unsolved),
             "max_offset_pct": round(100.0 * float(np.linalg.norm(offsets, axis=2).max()) / max(diag, 1e-300), 3),
             "time_ms": round(1e3 * (time.perf_counter() - t0), 1)}
    return InbetweenPath(np.flatnonzero(moving), times, np.ascontiguousarray(offsets[:, moving]),
                         np.ascontiguousarray(weights[:, moving]), stats, repair)


def path_key(faces, a, b, na, nb) -> str:
    """What a segment's correction depends on, hashed: the two lattices, their normals, the faces and
    this module's settings."""
    h = hashlib.sha256(json.dumps([CACHE_VERSION, SAMPLES, ROUNDS, MAX_REFINED, MIN_STEP, list(CHECKS), ITERATIONS,
                                   PROJECTIONS, MARGIN, SHADE_RING, MAX_SHARE]).encode())
    for x in (faces, a, b, na, nb):
        x = np.ascontiguousarray(x)
        h.update(f"{x.dtype.str}{x.shape}".encode())
        h.update(x.tobytes())
    return h.hexdigest()


def cached_path(cache_dir, faces, a, b, na, nb) -> InbetweenPath | None:
    """:func:`untangle_path`, kept in ``cache_dir`` (``inbetween-KEY.npz``) so that render nodes sharing
    the folder solve each segment once; a damaged entry is solved again. No ``cache_dir``: no cache."""
    if cache_dir is None:
        return untangle_path(faces, a, b, na, nb)
    file = Path(cache_dir) / f"inbetween-{path_key(faces, a, b, na, nb)[:32]}.npz"
    if file.is_file():
        try:
            return _load(file, faces, a, b, na, nb)
        except Exception:          # noqa: BLE001 (a damaged or foreign file is solved again)
            pass
    path = untangle_path(faces, a, b, na, nb)
    file.parent.mkdir(parents=True, exist_ok=True)

    def write(tmp):
        with open(tmp, "wb") as fh:
            if path is None:
                np.savez(fh, meta=np.array(json.dumps({"none": True})))
            else:
                np.savez(fh, meta=np.array(json.dumps({"stats": path.stats})), rows=path.rows, times=path.times,
                         offsets=path.offsets, weights=path.weights)

    atomic_write(file, write)
    return path


def _load(file: Path, faces, a, b, na, nb) -> InbetweenPath | None:
    with np.load(file) as z:
        meta = json.loads(str(z["meta"]))
        if meta.get("none"):
            return None
        rows, times, offsets, weights = (np.asarray(z[k]) for k in ("rows", "times", "offsets", "weights"))
    if offsets.shape != (len(times), len(rows), 3) or weights.shape != (len(times), len(rows)):
        raise ValueError(f"{file}: inconsistent arrays")
    repair = None
    if len(rows):
        blend = _Blend(np.asarray(faces), a, b, na, nb)
        repair = _Repair(blend, blend.end_flips())
    return InbetweenPath(rows, times, offsets, weights, {**meta["stats"], "cached": True}, repair)
