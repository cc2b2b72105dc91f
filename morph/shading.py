"""The normals an in-between lattice is shaded with (``[timeline] normals = "blend"``): the keyframes'
blended normals turned toward the lattice's own vertex normals by ``sin^2(pi t)``, or by per-vertex
weights where the in-between correction raises them (:mod:`morph.part_morph` for why;
:mod:`morph.inbetween` tests its triangles against this very rule). One place for the rule, so that
the player's frames and the correction's test cannot drift apart."""

from __future__ import annotations

import numpy as np

from .lattice import face_incidence
from .spherical import cross, normalise


class VertexNormals:
    """Area-weighted vertex normals of one triangle mesh for any positions of its points, with the
    vertex-by-face incidence and the faces' corners prepared once (a frame's hot path)."""

    def __init__(self, faces: np.ndarray, n: int):
        self.incidence = face_incidence(faces, n)
        self.corners = tuple(np.ascontiguousarray(faces[:, k], dtype=np.intp) for k in range(3))

    def __call__(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per face its geometric normal (twice its area), per vertex the unit area-weighted normal."""
        f0, f1, f2 = self.corners
        p0 = p.take(f0, axis=0)             # (take: a fifth of the time of fancy indexing here)
        g = cross(p.take(f1, axis=0) - p0, p.take(f2, axis=0) - p0)
        return g, normalise(self.incidence @ g)


def shading_normals(source: np.ndarray, own: np.ndarray, t: float, raised: np.ndarray | None = None) -> np.ndarray:
    """Unit shading normals at part time ``t``: the unit ``source`` normals (the keyframes' blend)
    turned toward the lattice's own unit normals ``own`` by ``sin^2(pi t)``, or by the per-vertex
    weights ``raised`` where higher."""
    w = np.sin(np.pi * t) ** 2
    if raised is not None:
        w = np.maximum(w, raised)[:, None]
    return normalise((1.0 - w) * source + w * own)
