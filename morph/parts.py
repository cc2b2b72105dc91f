"""Parts of a model (paper Fig. 2 and section 4): splitting, coordinate frames, quaternions, pairing.

A part is a piece of a model with its own lattice and its own coordinate frame (origin, orientation,
scale). Its shape is interpolated in part-local coordinates and placed by the interpolated frame:
translation linear, rotation by quaternion slerp along the shortest arc, scale geometric. A part with
a ``parent`` has its frame interpolated *relative to the parent's frame*, then composed with the
parent's interpolated frame, so an eye rides on a turning head instead of cutting the chord between
its two positions (the paper's Fig. 9).

Frames (``[[part]] frame``): ``bbox`` (the default: the centre of the part's bounding box, the world
axes, the box diagonal as scale; nothing rotates), ``node`` (the file's node transform of the part,
for parts split by ``objects`` from glTF scenes: :func:`node_frame`) or ``principal`` (the area-weighted centroid, the
principal axes of the points by decreasing spread, and their RMS radius as scale). Sign rule for the
principal axes, so the same shape always gets the same frame: each of the first two axes points toward
the side with the larger third moment (skew) of the points along it, or, for a symmetric spread, has
its largest component positive; the third is their cross product (a proper rotation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import MorphInputError

SPLITS = ("whole", "objects", "materials", "components")


# --- quaternions (w, x, y, z) ---------------------------------------------------------------------

def quat_from_matrix(r: np.ndarray) -> np.ndarray:
    """Unit quaternion of a proper rotation matrix (Shepperd's method), with w >= 0."""
    r = np.asarray(r, dtype=np.float64)
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s])
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(max(1.0 + r[i, i] - r[j, j] - r[k, k], 1e-300))
        q = np.empty(4)
        q[0] = (r[k, j] - r[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (r[j, i] + r[i, j]) / s
        q[1 + k] = (r[k, i] + r[i, k]) / s
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def _slerp_unit(q0, q1, t: float) -> tuple:
    """Slerp of two unit quaternions given as four floats (plain Python: for four numbers it is several
    times faster than NumPy, and it runs for every part of every frame)."""
    d = q0[0] * q1[0] + q0[1] * q1[1] + q0[2] * q1[2] + q0[3] * q1[3]
    if d < 0.0:
        q1, d = tuple(-x for x in q1), -d
    if d > 1.0 - 1e-9:                      # nearly the same: linear, renormalised
        q = [x + t * (y - x) for x, y in zip(q0, q1)]
    else:
        th = math.acos(min(d, 1.0))
        s0, s1 = math.sin((1 - t) * th) / math.sin(th), math.sin(t * th) / math.sin(th)
        q = [s0 * x + s1 * y for x, y in zip(q0, q1)]
    n = math.sqrt(sum(x * x for x in q))
    return tuple(x / n for x in q)


def _matrix_unit(q) -> np.ndarray:
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    return _matrix_unit(tuple(np.asarray(q, dtype=np.float64) / np.linalg.norm(q)))


def slerp(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    """Spherical linear interpolation along the shortest arc (``q`` and ``-q`` are the same rotation)."""
    unit = lambda q: tuple(np.asarray(q, dtype=np.float64) / np.linalg.norm(q))   # noqa: E731
    return np.array(_slerp_unit(unit(q0), unit(q1), t))


# --- frames ---------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class PartFrame:
    origin: np.ndarray          # (3,)
    rotation: np.ndarray        # (3, 3), columns are the part's axes in world coordinates
    scale: float

    def to_local(self, p: np.ndarray) -> np.ndarray:
        return (np.asarray(p, dtype=np.float64) - self.origin) @ self.rotation / self.scale

    def to_world(self, local: np.ndarray) -> np.ndarray:
        return self.origin + self.scale * (np.asarray(local, dtype=np.float64) @ self.rotation.T)

    def relative_to(self, parent: "PartFrame") -> "PartFrame":
        """This frame expressed in ``parent``'s coordinates."""
        return PartFrame(parent.to_local(self.origin), parent.rotation.T @ self.rotation, self.scale / parent.scale)

    def compose(self, relative: "PartFrame") -> "PartFrame":
        """The world frame of a child given in this frame's coordinates."""
        return PartFrame(self.to_world(relative.origin), self.rotation @ relative.rotation, self.scale * relative.scale)


def bbox_frame(points: np.ndarray) -> PartFrame:
    lo, hi = points.min(axis=0), points.max(axis=0)
    return PartFrame(0.5 * (lo + hi), np.eye(3), max(float(np.linalg.norm(hi - lo)), 1e-12))


def principal_frame(points: np.ndarray) -> PartFrame:
    """Centroid, principal axes (deterministic signs, see the module docstring), RMS radius."""
    p = np.asarray(points, dtype=np.float64)
    c = p.mean(axis=0)
    d = p - c
    w, v = np.linalg.eigh(d.T @ d / len(d))
    axes = v[:, np.argsort(w)[::-1]]
    for k in range(2):
        a = axes[:, k]
        proj = d @ a
        skew = float(np.mean(proj ** 3))
        spread = float(np.mean(np.abs(proj) ** 3)) + 1e-300
        if abs(skew) > 1e-6 * spread:
            sign = np.sign(skew)
        else:
            sign = np.sign(a[np.argmax(np.abs(a))])
        axes[:, k] = a * sign
    axes[:, 2] = np.cross(axes[:, 0], axes[:, 1])
    scale = max(float(np.sqrt(np.mean(np.sum(d * d, axis=1)))), 1e-12)
    return PartFrame(c, axes, scale)


def node_frame(world_from_node, centre, diagonal: float) -> PartFrame:
    """The frame of a file's node transform, in a model's normalised coordinates: its translation, the
    rotation of its linear part (polar decomposition, so shear and non-uniform scale are dropped) and
    its uniform scale (cube root of the determinant)."""
    m = np.asarray(world_from_node, dtype=np.float64)
    u, sv, vt = np.linalg.svd(m[:3, :3])
    r = u @ vt
    if np.linalg.det(r) < 0:                 # a mirrored node: keep a proper rotation
        u[:, -1] *= -1
        r = u @ vt
    scale = float(abs(np.linalg.det(m[:3, :3])) ** (1.0 / 3.0)) or 1.0
    return PartFrame((m[:3, 3] - centre) / diagonal, r, scale / diagonal)


def frame_of(points: np.ndarray, kind: str) -> PartFrame:
    return principal_frame(points) if kind == "principal" else bbox_frame(points)


def blend_frames(origin_a, origin_b, quat_a: tuple, quat_b: tuple, scale_a: float, scale_b: float, t: float,
                 linear_scale: bool = False) -> PartFrame:
    """The frame at ``t`` between two frames given by origin, unit quaternion (four floats) and scale:
    translation linear, rotation slerp (shortest arc), scale geometric, or linear where one end is a
    point (scale 0, which the geometric rule cannot reach)."""
    q = quat_a if quat_a == quat_b else _slerp_unit(quat_a, quat_b, t)
    scale = (1 - t) * scale_a + t * scale_b if linear_scale else scale_a ** (1 - t) * scale_b ** t
    return PartFrame((1 - t) * origin_a + t * origin_b, _matrix_unit(q), float(scale))


def interpolate_frame(a: PartFrame, b: PartFrame, t: float) -> PartFrame:
    """Translation linear, rotation slerp (shortest arc), scale geometric."""
    return blend_frames(a.origin, b.origin, tuple(quat_from_matrix(a.rotation)), tuple(quat_from_matrix(b.rotation)),
                        a.scale, b.scale, t)


# --- splitting and pairing ------------------------------------------------------------------------

def split_parts(mesh, mode: str, where: str) -> dict:
    """``{name: SourceMesh}`` by the file's structure: ``whole``, ``objects`` (glTF nodes/meshes, OBJ
    objects and groups), ``materials``, or ``components`` (welded connected pieces, largest first)."""
    from .mesh_io import connected_components

    if mode == "whole":
        return {"whole": mesh}
    if mode == "objects":
        labels, names = mesh.face_geometry, mesh.geometry_names
    elif mode == "materials":
        labels, names = mesh.face_material, tuple(m.name for m in mesh.materials)
    elif mode == "components":
        v, f = mesh.welded
        vlab = connected_components(f, len(v))
        labels = vlab[f[:, 0]]
        areas = np.bincount(labels, weights=mesh.face_areas())
        order = np.argsort(-areas)
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        labels = rank[labels]
        names = tuple(f"component{i}" for i in range(len(order)))
    else:
        raise MorphInputError(f"{where}: {mode!r} is not one of {', '.join(SPLITS)}")
    out = {}
    for i in np.unique(labels):
        name = str(names[i]) if i < len(names) else f"part{i}"
        base, n = name, 2
        while name in out:
            name, n = f"{base}_{n}", n + 1
        out[name] = mesh.submesh(labels == i, name)
    return out


def auto_pairs(a: dict, b: dict) -> dict:
    """Pair the parts of two models by the spatial overlap of their normalised frames: each part's
    ``(origin, scale)`` in the model's normalised coordinates; optimal assignment of the distance
    between origins plus the log scale ratio. ``{name_in_b: name_in_a}``; the larger model's extra
    parts stay unpaired."""
    from scipy.optimize import linear_sum_assignment

    na, nb = list(a), list(b)
    cost = np.array([[np.linalg.norm(a[x].origin - b[y].origin) + 0.25 * abs(np.log(a[x].scale / b[y].scale))
                      for y in nb] for x in na])
    rows, cols = linear_sum_assignment(cost)
    return {nb[c]: na[r] for r, c in zip(rows, cols)}
