"""A small pure-NumPy reference ray caster with the interface of :class:`morph.raycast.MitsubaRayCaster`.

Brute force Moeller-Trumbore over every (ray, triangle) pair in chunks: O(rays x triangles), meant for
tests on small meshes and as an independent check of the Mitsuba caster, not for production fits.
"""

from __future__ import annotations

import numpy as np

from .raycast import RayHits, _normalise


class NumpyRayCaster:
    """Reference caster: ``intersect(origins, directions, maxt)`` -> :class:`RayHits` (float64 throughout)."""

    build_ms = 0.0

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, chunk: int = 2_000_000):
        self.tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
        self.chunk = chunk

    def intersect(self, origins: np.ndarray, directions: np.ndarray, maxt: np.ndarray | None = None) -> RayHits:
        o = np.asarray(origins, dtype=np.float64)
        d, _ = _normalise(np.asarray(directions, dtype=np.float64))
        k = len(o)
        limit = np.full(k, np.inf) if maxt is None else np.asarray(maxt, dtype=np.float64)
        t_best = np.full(k, np.inf)
        f_best = np.full(k, -1, dtype=np.int64)
        uv_best = np.zeros((k, 2))
        v0 = self.tri[:, 0]
        e1 = self.tri[:, 1] - v0
        e2 = self.tri[:, 2] - v0
        step = max(1, self.chunk // max(len(self.tri), 1))
        for s in range(0, k, step):
            oo, dd = o[s:s + step, None, :], d[s:s + step, None, :]
            # Moeller-Trumbore: solve o + t d = v0 + b1 e1 + b2 e2
            p = np.cross(dd, e2[None])
            det = np.einsum("rfk,fk->rf", p, e1)
            ok = np.abs(det) > 1e-14
            inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
            tv = oo - v0[None]
            b1 = np.einsum("rfk,rfk->rf", tv, p) * inv
            q = np.cross(tv, e1[None])
            b2 = np.einsum("rk,rfk->rf", d[s:s + step], q) * inv
            t = np.einsum("fk,rfk->rf", e2, q) * inv
            good = ok & (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1) & (t > 0) & (t <= limit[s:s + step, None])
            t = np.where(good, t, np.inf)
            j = np.argmin(t, axis=1)
            rows = np.arange(len(j))
            tj = t[rows, j]
            hit = np.isfinite(tj)
            t_best[s:s + step] = tj
            f_best[s:s + step] = np.where(hit, j, -1)
            uv_best[s:s + step] = np.where(hit[:, None], np.stack([b1[rows, j], b2[rows, j]], 1), 0.0)
        bary = np.stack([1 - uv_best[:, 0] - uv_best[:, 1], uv_best[:, 0], uv_best[:, 1]], axis=1)
        bary[f_best < 0] = 0.0
        return RayHits(t_best, f_best, bary)
