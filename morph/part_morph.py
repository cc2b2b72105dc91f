"""Morphing models part by part (paper sections 2 and 4, and its part scenarios, 5.2 (4)).

Every keyframe model is split into parts (:func:`morph.parts.split_parts`); parts are paired across
keyframes into **tracks**, one per canonical part name (names after ``[keyframe.rename]``, or paired
automatically by the overlap of their normalised frames). Each part is fitted with its own lattice;
with ``principal`` or ``node`` frames it is fitted in its own coordinates, so its lattice sits the same
way on it in every keyframe however the part is turned; its shape is kept in part-local coordinates of
its frame (:class:`morph.parts.PartFrame`).

Per frame, a track's shape, colours and normals are interpolated in part-local coordinates with the
part's own timing (``[[part]] start/end``: the share of each segment during which it morphs), and
placed by the interpolated frame (relative to its parent's, for a part with a ``parent``). Everything
is in the keyframe models' normalised coordinates (each model centred on the bounding box of its
lattices and scaled to unit diagonal), as for whole models.

**Unequal part counts** (beyond the paper): a track missing from a keyframe grows out of, or shrinks
into, a point there: at its own place in the neighbouring keyframe (normalised coordinates), or at the
origin of the part named by ``grow_from``. Its scale goes linearly to 0 (the geometric rule cannot
reach 0).

Positions are float64 (the keyframes come back exactly); colours and normals float32, which is what
the renderer and the files keep. Normals are interpolated in part-local coordinates, rotated by the
frame and renormalised (the length of a blend of two unit vectors is known from their dot product,
kept per point). Between two models whose corresponding lattice triangles face very differently (the
duck's body and the triceratops' legs: half of them differ by more than 48 degrees), those normals
can point against the in-between lattice they shade: 550 of the duck -> triceratops pair's 16384
triangles at some in-between frame (and at neither end), rendered dark. So with ``[timeline] normals = "blend"`` (the
default) the frame's normals turn toward the lattice's own vertex normals by ``sin^2(pi t)`` of the
part's time (:meth:`TrackPlayer.blend_geometric_normals`): the keyframes keep their source normals
(``t`` = 0 or 1, with zero rate of change there, so no jump into the swap), and mid-morph the shading
follows the geometry (316 such triangles are left: where the in-between lattice itself crumples;
``benchmarks/bench_morph_quality.py``). With ``[timeline] untangle = true`` (the default, with blended
normals) those crumples get a correction, solved once per segment and zero at the keyframes
(:mod:`morph.inbetween`): 0 are left in the pair's in-between frames.
``"interpolated"`` keeps the interpolated normals alone (one mesh pass fewer per frame, no correction).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .inbetween import cached_path
from .parts import PartFrame, blend_frames, quat_from_matrix
from .shading import VertexNormals, shading_normals

GROWN_SCALE = 0.0

#: in-between normals (``[timeline] normals``): see the module doc
NORMALS = ("blend", "interpolated")
_EYE = np.eye(3)


@dataclass(frozen=True, eq=False)
class PartTrack:
    """One canonical part through the keyframes: per keyframe its local shape, colours, local normals,
    frame and whether the model has it."""

    name: str
    faces: np.ndarray
    local: tuple            # (n, 3) per keyframe
    colors: tuple
    normals: tuple          # local-frame normals per keyframe
    frames: tuple           # PartFrame per keyframe (a point frame where absent)
    present: tuple          # bool per keyframe
    start: float = 0.0
    end: float = 1.0
    parent: int | None = None     # index of the parent track
    grid: tuple = ()              # (rows, cols) of its lattice


def part_time(track: PartTrack, u: float) -> float:
    """The part's own progress through a segment, from the segment's eased time ``u``."""
    if track.end <= track.start:
        return 1.0 if u >= track.end else 0.0
    return float(min(max((u - track.start) / (track.end - track.start), 0.0), 1.0))


class TrackPlayer:
    """:func:`tracks_state` with everything a frame needs prepared once: per track and segment the
    differences between the keyframes, the frames' quaternions and the frames relative to the parent;
    output arrays are reused frame after frame (copy a result you keep). The frames are computed first
    (a few microseconds per part), then the parts' arrays are filled. (Threads over the parts were
    slower here: each part's arrays are too small to pay for the hand-over.)"""

    def __init__(self, tracks, untangle: bool = True, exact: bool = True, cache_dir=None):
        self.tracks = list(tracks)
        self.untangle = untangle
        self.cache_dir = cache_dir    # where solved in-between corrections are kept (morph.inbetween.cached_path)
        self.exact = exact            # check each corrected frame and repair it at its own time
        self.paths: dict = {}                         # (track, segment) -> InbetweenPath or None
        self._solved: list = []                       # keys of paths solved since take_solved()
        self._shade = [None] * len(self.tracks)      # per track: (rows, weights) of the last state()
        sizes = [len(t.local[0]) for t in self.tracks]
        self.slices = [slice(o, o + n) for o, n in zip(np.cumsum([0] + sizes[:-1]), sizes)]
        total = sum(sizes)
        # positions in float64 (exact keyframes); colours and normals in float32 (what renderers and files keep)
        self.pos = np.empty((total, 3))
        self.col, self.nor = np.empty((total, 3), np.float32), np.empty((total, 3), np.float32)
        f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)   # noqa: E731
        self.colors = [[f32(c) for c in t.colors] for t in self.tracks]
        self.normals = [[f32(n) for n in t.normals] for t in self.tracks]
        self._sq = [np.empty((n, 3), np.float32) for n in sizes]     # per point, repeated for x, y, z
        self._m = [np.empty((8, 3)) for _ in sizes]
        self._m32 = [np.empty((6, 3), np.float32) for _ in sizes]
        self.part_t = [0.0] * len(self.tracks)      # each track's own time in the last state()
        self._vertex_normals = [None] * len(self.tracks)  # per track, made once (blend_geometric_normals)
        # local shapes in homogeneous coordinates, so the frame is applied by one matrix product
        self.local4 = [[np.hstack([x, np.ones((len(x), 1))]) for x in t.local] for t in self.tracks]
        unit = lambda n: n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)   # noqa: E731
        # per segment, the first keyframe's positions and normals stacked on their differences and
        # transposed ((8, n) and (6, n)): a frame's blend, placed by its frame, is one product each (BLAS
        # takes the transposed operand without a copy) instead of a scale, a sum and a product
        self.delta = [[(np.ascontiguousarray(np.hstack([self.local4[j][k], self.local4[j][k + 1] - self.local4[j][k]]).T),
                        f32(t.colors[k + 1] - t.colors[k]),
                        f32(np.hstack([t.normals[k], t.normals[k + 1] - t.normals[k]]).T),
                        f32(np.repeat(1.0 - np.einsum("ij,ij->i", unit(t.normals[k]), unit(t.normals[k + 1])), 3)
                            .reshape(-1, 3)))
                       for k in range(len(t.local) - 1)] for j, t in enumerate(self.tracks)]

        self.quats = [[tuple(quat_from_matrix(f.rotation)) for f in t.frames]
                      for t in self.tracks]
        self.rel = []
        for t in self.tracks:
            per = []
            for k in range(len(t.local) - 1):
                p = t.parent
                if p is not None and all(self.tracks[p].present[j] and t.present[j] for j in (k, k + 1)):
                    ra = t.frames[k].relative_to(self.tracks[p].frames[k])
                    rb = t.frames[k + 1].relative_to(self.tracks[p].frames[k + 1])
                    per.append((ra, rb, tuple(quat_from_matrix(ra.rotation)), tuple(quat_from_matrix(rb.rotation))))
                else:
                    per.append(None)
            self.rel.append(per)

    def _frame(self, i: int, segment: int, u: float, cache: dict) -> PartFrame:
        """Track ``i``'s world frame at ``u`` (its parent's first, once per frame through ``cache``)."""
        if i in cache:
            return cache[i]
        tr = self.tracks[i]
        a, b = segment, segment + 1
        t = part_time(tr, u)
        rel = self.rel[i][a]
        if rel is not None:                 # relative to the parent's frame, then placed by it
            ra, rb, qa, qb = rel
            frame = self._frame(tr.parent, segment, u, cache).compose(
                blend_frames(ra.origin, rb.origin, qa, qb, ra.scale, rb.scale, t))
        else:
            fa, fb = tr.frames[a], tr.frames[b]
            frame = blend_frames(fa.origin, fb.origin, self.quats[i][a], self.quats[i][b], fa.scale, fb.scale, t,
                                 linear_scale=not (tr.present[a] and tr.present[b]))
        cache[i] = frame
        return frame

    def _fill(self, i: int, segment: int, t: float, frame: PartFrame) -> None:
        tr = self.tracks[i]
        sl = self.slices[i]
        pos, col, nor = self.pos[sl], self.col[sl], self.nor[sl]
        a, b = segment, min(segment + 1, len(tr.local) - 1)
        self.part_t[i] = t
        rt = frame.rotation.T
        m = self._m[i]                              # [[s R^T], [origin]], then t times that
        m[:3] = frame.scale * rt
        m[3] = frame.origin
        self._shade[i] = None
        if t == 0.0 or t == 1.0:
            k = a if t == 0.0 else b
            np.matmul(self.local4[i][k], m[:4], out=pos)
            col[:] = self.colors[i][k]
            if not (rt == _EYE).all():
                np.matmul(self.normals[i][k], rt.astype(np.float32), out=nor)
            else:
                nor[:] = self.normals[i][k]
        else:
            pos_ab, dc, nor_ab, one_minus_cos = self.delta[i][a]
            np.multiply(m[:4], t, out=m[4:])
            np.matmul(pos_ab.T, m, out=pos)           # ((1 - t) a + t b) placed
            path = self.path(i, a) if self.untangle else None
            if path is not None and len(path.rows):
                rows, offsets, weights = path.exact(t) if self.exact else (path.rows, *path.at(t))
                pos[rows] += offsets @ m[:3]
                self._shade[i] = (rows, weights)
            m32, t32, sq = self._m32[i], np.float32(t), self._sq[i]
            np.multiply(dc, t32, out=col)
            col += self.colors[i][a]
            m32[:3] = rt
            np.multiply(m32[:3], t32, out=m32[3:])
            np.matmul(nor_ab.T, m32, out=nor)
            # |(1-t) na + t nb|^2 = 1 - 2 t (1-t) (1 - na.nb) for unit na, nb: renormalise from that
            np.multiply(one_minus_cos, np.float32(-2.0 * t * (1.0 - t)), out=sq)
            sq += np.float32(1.0)
            np.maximum(sq, np.float32(1e-24), out=sq)
            np.sqrt(sq, out=sq)
            nor /= sq       # (repeated per coordinate: dividing by a broadcast column is 5 times slower)

    def path(self, i: int, segment: int):
        """Track ``i``'s in-between correction for ``segment`` (:mod:`morph.inbetween`), solved the first
        time it is needed; ``None`` where the plain blend needs none, and for a part that grows or shrinks
        in the segment (its shape does not morph: the frame's scale does)."""
        key = (i, segment)
        if key not in self.paths:
            tr = self.tracks[i]
            if not (tr.present[segment] and tr.present[segment + 1]):
                self.paths[key] = None
                return None
            self.paths[key] = cached_path(self.cache_dir, tr.faces, tr.local[segment], tr.local[segment + 1],
                                            tr.normals[segment], tr.normals[segment + 1])
            if self.paths[key] is not None:
                self._solved.append(key)
        return self.paths[key]

    def take_solved(self) -> list:
        """The ``(track, segment)`` keys of the corrections solved (or loaded) since the last call."""
        out, self._solved = self._solved, []
        return out

    def state(self, segment: int, u: float):
        cache: dict = {}
        jobs = []
        for i, tr in enumerate(self.tracks):
            last = segment + 1 >= len(tr.local)
            t = 0.0 if last else part_time(tr, u)
            frame = tr.frames[segment] if last else self._frame(i, segment, u, cache)
            jobs.append((i, segment, t, frame))
        for job in jobs:
            self._fill(*job)
        return self.pos, self.col, self.nor

    def blend_geometric_normals(self) -> np.ndarray:
        """After :meth:`state`: the normals of every track in mid-morph turned toward the lattice's own
        (area-weighted vertex normals of its interpolated positions) by ``sin^2(pi t)`` of its own time
        ``t`` (module doc); keyframes (``t`` of 0 or 1) keep theirs. In place; returns the normals."""
        for i, tr in enumerate(self.tracks):
            t = self.part_t[i]
            if not 0.0 < t < 1.0:
                continue
            sl = self.slices[i]
            if self._vertex_normals[i] is None:
                self._vertex_normals[i] = VertexNormals(tr.faces, sl.stop - sl.start)
            own = self._vertex_normals[i](self.pos[sl])[1]
            raised = None
            if self._shade[i] is not None:          # raised where the in-between correction says so
                rows, weights = self._shade[i]
                raised = np.zeros(sl.stop - sl.start)
                raised[rows] = weights
            self.nor[sl] = shading_normals(self.nor[sl], own, t, raised)
        return self.nor


def tracks_state(tracks, segment: int, u: float, untangle: bool = False):
    """Concatenated positions (float64), colours and normals (float32) of all tracks at eased time ``u``
    of ``segment`` (new arrays; :class:`TrackPlayer` reuses its own). The plain blend unless
    ``untangle``: the in-between correction is solved per player, which is what frames should use."""
    pos, col, nor = TrackPlayer(tracks, untangle=untangle).state(segment, u)
    return pos.copy(), col.copy(), nor.copy()


def concatenated_faces(tracks) -> np.ndarray:
    out, offset = [], 0
    for tr in tracks:
        out.append(tr.faces + offset)
        offset += len(tr.local[0])
    return np.concatenate(out)
