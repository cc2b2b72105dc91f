"""Ray casting against a source mesh: Mitsuba 3 (Embree BVH on the CPU, OptiX on the GPU).

Both casters here and :class:`morph.raycast_numpy.NumpyRayCaster` share one interface::

    caster = MitsubaRayCaster(vertices (n, 3), faces (m, 3))
    hits = caster.intersect(origins (k, 3), directions (k, 3), maxt (k,) or None)

``directions`` need not be unit length; ``hits.t`` is the world-space distance along the normalised
direction (``inf`` on a miss), ``hits.face`` the hit triangle (-1 on a miss) and ``hits.bary`` ``(k, 3)``
the barycentric weights of its three vertices (``b0 = 1 - b1 - b2``). All rays go to the backend in one
batch. The mesh is built in memory (no temporary files).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from . import backend


@dataclass(frozen=True, eq=False)
class RayHits:
    """Result of a batch of rays: ``t`` ``(k,)``, ``face`` ``(k,)`` int, ``bary`` ``(k, 3)``."""

    t: np.ndarray
    face: np.ndarray
    bary: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        return self.face >= 0


def _normalise(directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    length = np.linalg.norm(directions, axis=1)
    return directions / np.where(length > 0, length, 1.0)[:, None], length


class MitsubaRayCaster:
    """Mitsuba 3 scene holding one triangle mesh, for batched ``ray_intersect_preliminary`` queries."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        mi, dr = backend.load()
        vertices = np.asarray(vertices, dtype=np.float64)
        faces = np.asarray(faces, dtype=np.int64)
        self._mi, self._dr = mi, dr
        t0 = time.perf_counter()
        # Mitsuba stores float32 positions: cast relative to the centre to keep precision
        self.origin = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
        mesh = mi.Mesh("source", len(vertices), len(faces), has_vertex_normals=False,
                       has_vertex_texcoords=False)
        params = mi.traverse(mesh)
        params["vertex_positions"] = mi.Float(np.ascontiguousarray(
            (vertices - self.origin).astype(np.float32).ravel()))
        params["faces"] = mi.UInt32(np.ascontiguousarray(faces.astype(np.uint32).ravel()))
        params.update()
        self.scene = mi.load_dict({"type": "scene", "source": mesh})
        dr.eval()
        dr.sync_thread()
        self.build_ms = (time.perf_counter() - t0) * 1e3
        self._lock = threading.Lock()     # (one batch at a time: the refinement places layouts on two threads)

    def intersect(self, origins: np.ndarray, directions: np.ndarray, maxt: np.ndarray | None = None) -> RayHits:
        mi = self._mi
        d, _ = _normalise(np.asarray(directions, dtype=np.float64))
        o = (np.asarray(origins, dtype=np.float64) - self.origin).astype(np.float32)
        d = d.astype(np.float32)
        ray = mi.Ray3f(mi.Point3f(*(np.ascontiguousarray(x) for x in o.T)),
                       mi.Vector3f(*(np.ascontiguousarray(x) for x in d.T)))
        if maxt is not None:
            ray.maxt = mi.Float(np.asarray(maxt, dtype=np.float32))
        with self._lock:
            pi = self.scene.ray_intersect_preliminary(ray)
            hit = pi.is_valid()
            # evaluate every output in one kernel launch (else each conversion re-traces the rays)
            self._dr.eval(hit, pi.t, pi.prim_index, pi.prim_uv)
            valid = np.array(hit, dtype=bool)
            t = np.where(valid, np.array(pi.t, dtype=np.float64), np.inf)
            face = np.where(valid, np.array(pi.prim_index, dtype=np.int64), -1)
            with np.errstate(invalid="ignore"):  # prim_uv is undefined (may be NaN) on a miss
                uv = np.nan_to_num(np.array(pi.prim_uv, dtype=np.float32).T.reshape(-1, 2).astype(np.float64))
        bary = np.stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
        bary[~valid] = 0.0
        return RayHits(t, face, bary)
