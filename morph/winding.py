"""Generalised winding number (Jacobson et al. 2013): the solid angle a triangle mesh subtends at a
point, over 4 pi. About 1 inside a closed, outward-facing mesh, 0 outside, and a graceful in-between
for open or messy meshes; used to tell that a camera sits inside a model."""

from __future__ import annotations

import numpy as np


def winding_number(point, vertices: np.ndarray, faces: np.ndarray) -> float:
    """Sum of the signed solid angles of ``faces`` seen from ``point`` (Van Oosterom & Strackee), / 4 pi."""
    a, b, c = (np.asarray(vertices, np.float64)[faces[:, i]] - np.asarray(point, np.float64) for i in range(3))
    la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
    det = np.einsum("ij,ij->i", a, np.cross(b, c))
    den = la * lb * lc + np.einsum("ij,ij->i", a, b) * lc + np.einsum("ij,ij->i", b, c) * la \
        + np.einsum("ij,ij->i", c, a) * lb
    return float(2.0 * np.arctan2(det, den).sum() / (4.0 * np.pi))
