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

    def __init__(self, mesh, center: np.ndarray, world_from_local: np.ndarray):
        self.center = center
        self.rot = world_from_local
        welded_vertices, _ = mesh.welded
        self.edge_keys, self.face_edges = mesh.edge_table
        self.pos = (welded_vertices - center) @ world_from_local   # welded positions in the lattice frame

    def inside_points(self, height: float) -> list[np.ndarray]:
        """World-space inside points, one per loop of the cross-section at local height ``height``."""
        return self.inside_points_many([height])[0]

    def inside_points_many(self, heights) -> list[list[np.ndarray]]:
        """:meth:`inside_points` for several heights, with the plane tests of all of them in one pass."""
        heights = np.asarray(heights, dtype=np.float64)
        y_all = self.pos[None, :, 1] - heights[:, None]                  # (h, n)
        y_all = np.where(np.abs(y_all) < 1e-12, 1e-12, y_all)           # nudge vertices off the plane
        above = y_all > 0
        ea, eb = self.edge_keys[:, 0], self.edge_keys[:, 1]
        crossing = above[:, ea] != above[:, eb]                          # (h, e)
        n_cut = crossing[:, self.face_edges].sum(axis=2)                 # (h, m)
        return [self._loops(heights[i], y_all[i], crossing[i], np.flatnonzero(n_cut[i] == 2))
                for i in range(len(heights))]

    def _loops(self, height, y, crossing, faces_cut) -> list[np.ndarray]:
        if len(faces_cut) == 0:
            return []
        ea, eb = self.edge_keys[:, 0], self.edge_keys[:, 1]
        fe = self.face_edges
        sides = crossing[fe[faces_cut]]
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
