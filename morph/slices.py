"""Cross-sections of the source in the plane of a row slice, for automatic reference points.

A reference point from which every search line of a slice reaches the source must lie *inside* the
source's cross-section: a segment from outside the model to a point inside it always crosses the
surface. The paper's default (the mean of the slice's lattice points) lies on the ellipsoid's axis,
which misses off-centre sections and sections of several pieces (legs). For arc division we therefore
cut the source with the slice's plane, group the cut segments into loops (joined through shared, welded
mesh edges), and give each loop an inside point: the midpoint of the longest inside interval of the
loop's even-odd scanline through its mean point.
"""

from __future__ import annotations

import numpy as np


def _components(pairs: np.ndarray, n: int) -> np.ndarray:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(g, directed=False)[1]


class SliceCutter:
    """Cut a mesh with planes ``dot(x - origin, axis) = h`` and return inside points of the loops."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, welded_faces: np.ndarray,
                 center: np.ndarray, world_from_local: np.ndarray):
        self.center = center
        self.rot = world_from_local
        self.local = (vertices - center) @ world_from_local     # (n, 3) in the lattice frame
        self.faces = welded_faces
        edges = np.sort(np.stack([welded_faces[:, [0, 1]], welded_faces[:, [1, 2]], welded_faces[:, [2, 0]]], 1), 2)
        flat = edges.reshape(-1, 2)
        n_w = int(welded_faces.max()) + 1
        keys, inv = np.unique(flat[:, 0] * n_w + flat[:, 1], return_inverse=True)
        self.edge_keys = np.stack([keys // n_w, keys % n_w], axis=1)
        self.face_edges = inv.reshape(-1, 3)                     # (m, 3) edge id per face side
        # welded positions: take the first vertex of each welded id
        pos = np.zeros((n_w, 3))
        pos[welded_faces.ravel()] = self.local[faces.ravel()]
        self.pos = pos

    def inside_points(self, height: float) -> list[np.ndarray]:
        """World-space inside points, one per loop of the cross-section at local height ``height``."""
        y = self.pos[:, 1] - height
        y = np.where(np.abs(y) < 1e-12, 1e-12, y)                # nudge vertices off the plane
        ea, eb = self.edge_keys[:, 0], self.edge_keys[:, 1]
        crossing = (y[ea] > 0) != (y[eb] > 0)
        fe = self.face_edges
        cut = crossing[fe]                                        # (m, 3)
        faces_cut = np.flatnonzero(cut.sum(axis=1) == 2)
        if len(faces_cut) == 0:
            return []
        sides = cut[faces_cut]
        # the two crossing edges of each cut face form one segment
        first = fe[faces_cut, np.argmax(sides, axis=1)]
        last = fe[faces_cut, 2 - np.argmax(sides[:, ::-1], axis=1)]
        segs = np.stack([first, last], axis=1)                    # edge ids
        used, inv = np.unique(segs, return_inverse=True)
        inv = inv.reshape(-1, 2)
        label = _components(inv, len(used))[inv[:, 0]]
        # crossing point of each used edge, in the plane's (x, z) coordinates
        a, b = self.pos[ea[used]], self.pos[eb[used]]
        s = y[ea[used]] / (y[ea[used]] - y[eb[used]])
        pts = a + s[:, None] * (b - a)
        xz = pts[:, [0, 2]]
        out = []
        for lab in np.unique(label):
            seg = inv[label == lab]
            p0, p1 = xz[seg[:, 0]], xz[seg[:, 1]]
            zc = float(np.concatenate([p0[:, 1], p1[:, 1]]).mean())
            zc += 1e-9 * (1.0 + abs(zc))
            straddle = (p0[:, 1] > zc) != (p1[:, 1] > zc)
            if straddle.sum() < 2:
                continue
            q0, q1 = p0[straddle], p1[straddle]
            xs = np.sort(q0[:, 0] + (zc - q0[:, 1]) / (q1[:, 1] - q0[:, 1]) * (q1[:, 0] - q0[:, 0]))
            pairs = xs[: len(xs) // 2 * 2].reshape(-1, 2)
            best = pairs[np.argmax(pairs[:, 1] - pairs[:, 0])]
            out.append(np.array([0.5 * (best[0] + best[1]), height, zc]))
        # a canonical order in the lattice frame (by longitude), independent of vertex numbering
        out.sort(key=lambda q: (np.arctan2(q[2], q[0]), q[0] ** 2 + q[2] ** 2))
        return [q @ self.rot.T + self.center for q in out]
