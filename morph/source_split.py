"""A coarse source split 1-to-4 at its edges' midpoints, for the spherical map of the refinement.

The density equalisation (:func:`morph.spherical.equalise_density`) moves the map's vertices. On a
model of a few hundred faces (a subdivision control mesh: the odedstein penguin's has 398 for a lattice
of 8192 points) each vertex carries a large part of the sphere, one step is limited by the worst few
faces, and the flow stalls far from even (the penguin's map left 44% of its area uncovered, so it went
to the envelope: 521 flipped triangles). The same surface split into smaller flat triangles has the
vertices the flow needs; the split changes no point of the surface, so a lattice fitted on it lies on
the model, and its points' faces and barycentrics are turned back into the model's own
(:func:`to_parent`) before the attributes are read there.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .mesh_io import SourceMesh

# barycentrics, in the parent's corners, of the corners of the four children of face (a, b, c) with
# edge midpoints ab, bc, ca: (a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca); each keeps the winding
_CHILD = np.array([[[1, 0, 0], [.5, .5, 0], [.5, 0, .5]],
                   [[.5, .5, 0], [0, 1, 0], [0, .5, .5]],
                   [[.5, 0, .5], [0, .5, .5], [0, 0, 1]],
                   [[.5, .5, 0], [0, .5, .5], [.5, 0, .5]]])


@dataclasses.dataclass(frozen=True, eq=False)
class SplitSource:
    """``mesh``: the split model; ``parent (m2,)``: each face's face of the original; ``bary (m2, 3, 3)``:
    its corners' barycentrics on that face; ``levels``: the 1-to-4 splits made."""

    mesh: SourceMesh
    parent: np.ndarray
    bary: np.ndarray
    levels: int


def split_levels(faces: int, points: int) -> int:
    """The splits that give at least one face per two lattice points (0 where there are already)."""
    levels = 0
    while faces * 4 ** levels < points / 2:
        levels += 1
    return levels


def _midpoints(x: np.ndarray | None, ends: np.ndarray, unit: bool = False) -> np.ndarray | None:
    if x is None:
        return None
    mid = 0.5 * (x[ends[:, 0]] + x[ends[:, 1]])
    if unit:
        mid /= np.maximum(np.linalg.norm(mid, axis=1, keepdims=True), 1e-300)
    return np.concatenate([x, mid])


def split_source(mesh: SourceMesh, levels: int) -> SplitSource:
    """``mesh`` split 1-to-4 ``levels`` times; per-vertex attributes at a midpoint are the mean of the
    edge's ends (normals made unit), per-face ones are the parent's."""
    parent = np.arange(len(mesh.faces))
    bary = np.broadcast_to(np.eye(3), (len(mesh.faces), 3, 3)).copy()
    cur = mesh
    for _ in range(levels):
        f = cur.faces
        m = len(f)
        sides = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        ends, inv = np.unique(np.sort(sides, axis=1), axis=0, return_inverse=True)
        ab, bc, ca = (len(cur.vertices) + inv.reshape(3, m)).astype(np.int64)
        a, b, c = f.T
        faces = np.stack([np.stack([a, ab, ca], 1), np.stack([ab, b, bc], 1), np.stack([ca, bc, c], 1),
                          np.stack([ab, bc, ca], 1)], axis=1).reshape(-1, 3)
        rep = lambda x: None if x is None else np.repeat(x, 4, axis=0)   # noqa: E731
        cur = dataclasses.replace(
            cur, vertices=_midpoints(cur.vertices, ends), faces=faces, normals=_midpoints(cur.normals, ends, unit=True),
            uv=_midpoints(cur.uv, ends), vertex_colors=_midpoints(cur.vertex_colors, ends), face_colors=rep(cur.face_colors),
            face_material=rep(cur.face_material), face_geometry=rep(cur.face_geometry))
        bary = np.einsum("kij,pjd->pkid", _CHILD, bary).reshape(-1, 3, 3)
        parent = np.repeat(parent, 4)
    return SplitSource(cur, parent, bary, levels)


def to_parent(split: SplitSource, face: np.ndarray, bary: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Faces and barycentrics on the split model -> on the original (a face of -1 stays -1)."""
    ok = face >= 0
    f = np.where(ok, split.parent[np.maximum(face, 0)], -1)
    b = np.where(ok[:, None], np.einsum("kj,kjd->kd", bary, split.bary[np.maximum(face, 0)]), bary)
    return f, b


def to_child(split: SplitSource, face: np.ndarray, bary: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Faces and barycentrics on the original -> on the split model: at each level, the child that
    holds the point (a corner's child where its weight is at least a half, else the middle one)."""
    f, b = face.copy(), bary.copy()
    ok = f >= 0
    for _ in range(split.levels):
        k = np.where(b[:, 0] >= 0.5, 0, np.where(b[:, 1] >= 0.5, 1, np.where(b[:, 2] >= 0.5, 2, 3)))
        b0, b1, b2 = b.T
        new = np.select([k[:, None] == 0, k[:, None] == 1, k[:, None] == 2],
                        [np.stack([2 * b0 - 1, 2 * b1, 2 * b2], 1), np.stack([2 * b0, 2 * b1 - 1, 2 * b2], 1),
                         np.stack([2 * b0, 2 * b1, 2 * b2 - 1], 1)],
                        np.stack([1 - 2 * b2, 1 - 2 * b0, 1 - 2 * b1], 1))
        f = np.where(ok, 4 * f + k, -1)
        b = np.where(ok[:, None], new, b)
    return f, b
