"""Exact closest points on a triangle mesh, in NumPy (for fit reports, pins and refinement).

``closest_points(queries (q, 3), vertices (n, 3), faces (m, 3))`` returns the closest surface point,
its triangle, barycentric weights and the distance, exactly (point-to-triangle, Ericson's region
test), not to the nearest vertex. Candidate triangles come from a k-d tree of sites (see
:class:`ClosestPointIndex`) with a proof that no triangle outside the candidates is closer; the few
queries without that proof are retried with more candidates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .backend import thread_count
from .spherical import face_areas, gather, row_norm


def point_triangle(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray):
    """Closest points of ``p`` on triangles ``(a, b, c)``, all ``(k, 3)``: returns ``(point, bary)``.
    (The regions are assigned in place, on the queries in each, rather than by ``np.where`` on all.)"""
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        # interior of the face
        denom = va + vb + vc
        nz = denom != 0
        v = np.full(len(p), 1 / 3)
        w = np.full(len(p), 1 / 3)
        np.divide(vb, denom, out=v, where=nz)
        np.divide(vc, denom, out=w, where=nz)
        u = 1 - v - w
        bary = np.stack([u, v, w], axis=1)
        # edge regions (later assignments take precedence in Ericson's order, so apply in reverse)
        e43, e56 = d4 - d3, d5 - d6
        m = np.flatnonzero((va <= 0) & (e43 >= 0) & (e56 >= 0))
        t = e43[m] / (e43[m] + e56[m])
        bary[m, 0], bary[m, 1], bary[m, 2] = 0, 1 - t, t
        m = np.flatnonzero((vb <= 0) & (d2 >= 0) & (d6 <= 0))
        t = d2[m] / (d2[m] - d6[m])
        bary[m, 0], bary[m, 1], bary[m, 2] = 1 - t, 0, t
        m = np.flatnonzero((vc <= 0) & (d1 >= 0) & (d3 <= 0))
        t = d1[m] / (d1[m] - d3[m])
        bary[m, 0], bary[m, 1], bary[m, 2] = 1 - t, t, 0
    # vertex regions
    bary[(d6 >= 0) & (d5 <= d6)] = (0, 0, 1)
    bary[(d3 >= 0) & (d4 <= d3)] = (0, 1, 0)
    bary[(d1 <= 0) & (d2 <= 0)] = (1, 0, 0)
    bary = np.nan_to_num(bary, nan=1 / 3, copy=False)
    point = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
    return point, bary


@dataclass(frozen=True, eq=False)
class Closest:
    """``point`` ``(q, 3)``, ``face`` ``(q,)``, ``bary`` ``(q, 3)``, ``distance`` ``(q,)``."""

    point: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    distance: np.ndarray


def _subdivision_barycentrics(n: int) -> np.ndarray:
    """Centroids ``(n*n, 3)`` of the ``n x n`` regular subdivision of a triangle, barycentric."""
    out = []
    for i in range(n):
        for j in range(n - i):
            out.append(((i + 1 / 3) / n, (j + 1 / 3) / n))
            if i + j <= n - 2:
                out.append(((i + 2 / 3) / n, (j + 2 / 3) / n))
    b = np.array(out)
    return np.stack([1 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]], axis=1)


#: a site covers at most this share of the mesh's diagonal: a low-poly mesh's big faces are split, so that
#: the proof below holds among the first nearest sites (the quaternius Vase's faces are 11% of its
#: diagonal across: of the queries at its lattice's face centres, 7% were proven among the first 16
#: sites, then 72%, and a query of them all took 237 ms instead of 676; its fit report about 2.4 ->
#: 1.8 s). The distances are the same; where a closest point lies on an edge, which of its two faces is
#: named can change (the paper stage's Vase lattice: 296 -> 293 faces counted flipped)
SITE_SHARE = 0.04


#: the unproven queries are asked again with this many times as many sites (x4 before: 57% of the penguin
#: refinement's exact queries went past 16, and 83% of those needed no more than 32; its k-d queries of
#: the exact chain 168 -> 119 ms, the same answers for all 16 meshes' lattices)
GROWTH = 2


#: k-d queries of at least this many points run on all the process's threads (:func:`morph.backend.thread_count`;
#: the same answers): 16k lattice face centres at k = 4 took 22.5 -> 11.6 ms on 2 cores, 4k 5.3 -> 3.3 ms. In
#: the refinement (median of 3 fits, alternated in one process) the k-d time went LeePerrySmith 316 -> 270
#: ms, spot 212 -> 184, Duck 143 -> 139 (at 8000 points: 261, 170, 138), a share of the fit within its
#: noise. Smaller ones stay on one (1k: 1.17 -> 0.99 ms on their own, but the refinement's many small
#: queries were slower on two: LeePerrySmith's k-d time 254-271 -> 317-325 ms)
PARALLEL_QUERIES = 2000


#: sites taken at once by :meth:`ClosestPointIndex.distance_within` (a coverage check's far samples on
#: spot's layouts: 82 in the ball at the median, more than 128 for 27 of 117 and than 256 for 6)
BALL_SITES = 256


class ClosestPointIndex:
    """Reusable closest-point structure over one triangle mesh.

    The k-d tree holds *sites*: each triangle's centroid, or for a triangle larger than the site
    radius ``R`` the centroids of its regular ``n x n`` subdivision, so that every point of every triangle
    lies within ``R`` of one of its own sites. If the ``k``-th nearest site is farther than ``d + R``
    (``d`` the best exact distance among the candidates), no other triangle can be closer. Among the
    candidates, a triangle is solved only where its nearest site, less its own site radius, is no
    farther than the first candidate's distance: no other can be nearer (duck's lattice centres on the
    source: 150 -> 92 ms, the same answers).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, max_split: int = 48, site_percentile: float = 50):
        """``site_percentile``: the triangles' size (centroid to farthest corner) at this percentile is the
        site radius ``R``, within ``SITE_SHARE`` of the diagonal, and not under the largest's over
        ``max_split``."""
        from scipy.spatial import cKDTree

        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        tri = gather(self.vertices, self.faces)
        self.tri = tri
        # (corner by corner: the same sums as ``tri.mean(axis=1)`` and the norms along ``axis=2``, bit for
        # bit, without NumPy's slow reductions along an axis of three)
        c0, c1, c2 = tri[:, 0], tri[:, 1], tri[:, 2]
        centroid = (c0 + c1 + c2) / 3
        radius = np.maximum(np.maximum(row_norm(c0 - centroid), row_norm(c1 - centroid)), row_norm(c2 - centroid))
        diagonal = float(np.linalg.norm(self.vertices.max(axis=0) - self.vertices.min(axis=0))) if len(tri) else 0.0
        site_r = max(min(float(np.percentile(radius, site_percentile)), SITE_SHARE * diagonal),
                     float(radius.max()) / max_split, 1e-300)
        level = np.clip(np.ceil(radius / site_r).astype(np.int64), 1, max_split)
        sites, owner = [centroid[level == 1]], [np.flatnonzero(level == 1)]
        for n in np.unique(level[level > 1]):
            ids = np.flatnonzero(level == n)
            b = _subdivision_barycentrics(int(n))
            sites.append(np.einsum("sk,tkd->tsd", b, tri[ids]).reshape(-1, 3))
            owner.append(np.repeat(ids, len(b)))
        self.owner = np.concatenate(owner)
        self.site_radius = radius / level      # per triangle: every point of it is this near one of its sites
        self.radius = float(self.site_radius.max())
        self.margin = 1e-9 * diagonal          # (rounding, in the bounds below)
        # (built faster; compact nodes or a balanced tree are queried faster on their own, spot's source
        # sites at k = 16: 50.6 -> 35.4 or 31.8 ms, but in the refinement, whose coverage checks build an
        # index every time, neither was clearly faster: -5% to +9% by mesh)
        self.tree = cKDTree(np.concatenate(sites), balanced_tree=False, compact_nodes=False)

    def query(self, queries: np.ndarray, k: int = 16, exact: bool = True, within: float | None = None) -> Closest:
        """Closest points of ``queries (q, 3)``. ``exact=False``: the best of the ``k`` triangles of the
        nearest sites only, without the proof (queries far from the surface stay cheap). ``within``: the
        answer is exact only where the distance is at most ``within``; elsewhere it is the best found, and
        more than ``within`` for sure (the search stops once no triangle left can be within it: whether a
        point lies within a distance, without the far points' slow proofs)."""
        queries = np.asarray(queries, dtype=np.float64)
        nq = len(queries)
        dist = np.full(nq, np.inf)
        face = np.full(nq, -1, dtype=np.int64)
        point = np.zeros((nq, 3))
        bary = np.zeros((nq, 3))
        todo = np.arange(nq)
        n_sites = len(self.owner)
        kk = min(k, n_sites)
        done = 0       # the nearest sites whose triangles are solved (a query asked again: its first ones)
        while len(todo):
            qt = gather(queries, todo)
            cd, ci = self.tree.query(qt, k=kk, workers=thread_count() if len(qt) >= PARALLEL_QUERIES else 1)
            cd = cd.reshape(len(todo), kk)
            cand = self.owner[ci.reshape(len(todo), kk)]
            d = np.full((len(todo), kk), np.inf)
            if not done:
                # the first candidate's triangle of each query bounds the distance ...
                t = np.take(self.tri, cand[:, 0], axis=0)
                pt0, b0 = point_triangle(qt, t[:, 0], t[:, 1], t[:, 2])
                d[:, 0] = row_norm(pt0 - qt)
                bound = np.minimum(d[:, 0], dist[todo]) + self.margin
            else:
                # ... or the best so far, where the first ``done`` sites' triangles are solved: only the
                # sites beyond them are new, the same answers as solving all again (none of the first is
                # nearer than the best of them; the exact queries of a refinement, replayed: spot 192 -> 147 ms,
                # penguin 228 -> 186, LeePerrySmith 223 -> 186, the same answers)
                pt0 = b0 = np.zeros((len(todo), 3))     # (never a winner: column 0 stays at inf)
                bound = dist[todo] + self.margin
            # ... so only the triangles that can be nearer are solved (a triangle is no nearer than its
            # nearest site less its site radius), each (query, triangle) pair once: the sites of a split
            # triangle name it several times
            need = (cd - self.site_radius[cand] <= bound[:, None]) & (cand != cand[:, :1])
            need[:, :done] = False
            r, c = np.nonzero(need)
            _, first, back = np.unique(r * len(self.faces) + cand[r, c], return_index=True, return_inverse=True)
            qu = gather(qt, r[first])
            t = np.take(self.tri, cand[r[first], c[first]], axis=0)
            pt_u, b_u = point_triangle(qu, t[:, 0], t[:, 1], t[:, 2])
            d[r, c] = row_norm(pt_u - qu)[back]
            j = np.argmin(d, axis=1)
            rows = np.arange(len(todo))
            at = np.full((len(todo), kk), -1)
            at[r, c] = back
            sel = at[rows, j]
            win_pt = np.where((j == 0)[:, None], pt0, pt_u[np.maximum(sel, 0)] if len(pt_u) else pt0)
            win_b = np.where((j == 0)[:, None], b0, b_u[np.maximum(sel, 0)] if len(b_u) else b0)
            better = d[rows, j] < dist[todo]
            ii = todo[better]
            dist[ii] = d[rows, j][better]
            face[ii] = cand[rows, j][better]
            point[ii] = win_pt[better]
            bary[ii] = win_b[better]
            if kk >= n_sites or not exact:
                break
            # proven when the k-th site is farther than best distance + site radius
            todo = todo[cd[:, -1] < (dist[todo] if within is None else
                                     np.minimum(dist[todo], within + self.margin)) + self.radius]
            done, kk = kk, min(n_sites, kk * GROWTH)
        return Closest(point, face, bary, dist)

    def bound_within(self, queries: np.ndarray, within: float, k: int = 8) -> np.ndarray:
        """Per query, whether the best of the triangles of its ``k`` nearest sites is within ``within``:
        ``query(queries, k, exact=False).distance <= within``, the same answers. A query whose first
        candidate is within is done; for the others only the triangles whose site, less their own site
        radius, is within ``within`` are solved (no other can be), not those that can only beat the first
        candidate (a coverage check's 2048 samples on spot's lattice: 7.4 -> 3.7 ms, min of 9)."""
        queries = np.asarray(queries, dtype=np.float64)
        if not len(queries):
            return np.zeros(0, dtype=bool)
        kk = min(k, len(self.owner))
        cd, ci = self.tree.query(queries, k=kk, workers=thread_count() if len(queries) >= PARALLEL_QUERIES else 1)
        cd, cand = cd.reshape(len(queries), kk), self.owner[ci.reshape(len(queries), kk)]
        t = np.take(self.tri, cand[:, 0], axis=0)
        pt, _ = point_triangle(queries, t[:, 0], t[:, 1], t[:, 2])
        near = row_norm(pt - queries) <= within
        rest = np.flatnonzero(~near)
        cd, cand = cd[rest], cand[rest]
        r, c = np.nonzero((cd - self.site_radius[cand] <= within + self.margin) & (cand != cand[:, :1]))
        if len(r):
            rows, d = self._pair_distances(queries, rest[r], cand[r, c])
            near[rows[d <= within]] = True
        return near

    def _pair_distances(self, queries: np.ndarray, rows: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The distances of ``queries[rows]`` from the triangles ``tri`` (as many), each (query, triangle)
        pair once (the sites of a split triangle name it several times): ``(rows, distances)``, the pairs
        in the order of ``(row, triangle)``."""
        _, first = np.unique(rows * len(self.faces) + tri, return_index=True)
        rows, tri = rows[first], tri[first]
        q = gather(queries, rows)
        t = np.take(self.tri, tri, axis=0)
        pt, _ = point_triangle(q, t[:, 0], t[:, 1], t[:, 2])
        return rows, row_norm(pt - q)

    def distance_within(self, queries: np.ndarray, within: float, k: int = BALL_SITES) -> np.ndarray:
        """Distances ``(q,)`` of ``queries`` from the mesh, exact where at most ``within`` and more than
        ``within`` (the best found, or inf) elsewhere: the answers of ``query(..., within=within)`` to the
        question whether a point lies within that distance. The only triangles that can are those with a
        site within ``within`` plus the largest site radius: up to ``k`` sites in that ball are taken at
        once from the k-d tree (instead of the nearest 16, 32, 64, ... until the proof holds: a coverage
        check's far samples, whose proof needs the sites of the largest triangles' reach), each triangle
        solved where its site, less its own site radius, is within ``within``; the queries with more than
        ``k`` sites in the ball get :meth:`query`."""
        queries = np.asarray(queries, dtype=np.float64)
        out = np.full(len(queries), np.inf)
        if not len(queries):
            return out
        reach = within + self.radius + self.margin
        kk = min(k, len(self.owner))
        cd, ci = self.tree.query(queries, k=kk, distance_upper_bound=reach,
                                 workers=thread_count() if len(queries) >= PARALLEL_QUERIES else 1)
        cd, ci = cd.reshape(len(queries), kk), ci.reshape(len(queries), kk)
        full = np.isfinite(cd[:, -1]) & (kk < len(self.owner))     # (more sites in the ball than taken)
        found = np.isfinite(cd) & ~full[:, None]
        cand = self.owner[np.where(found, ci, 0)]
        need = found & (cd - self.site_radius[cand] <= within + self.margin)
        r, c = np.nonzero(need)
        if len(r):
            rows, d = self._pair_distances(queries, r, cand[r, c])
            np.minimum.at(out, rows, d)
        if full.any():
            out[full] = self.query(queries[full], within=within).distance
        return out


def closest_points(queries, vertices, faces) -> Closest:
    """One-shot :meth:`ClosestPointIndex.query`."""
    return ClosestPointIndex(vertices, faces).query(queries)


def sample_surface(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int = 0):
    """Area-weighted uniform samples on a mesh: ``(points (count, 3), face (count,))`` (deterministic)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    tri = gather(vertices, faces)
    area = face_areas(vertices, faces)
    rng = np.random.default_rng(seed)
    f = rng.choice(len(faces), size=count, p=area / area.sum())
    r1, r2 = rng.random(count), rng.random(count)
    s = np.sqrt(r1)
    # uniform barycentrics on a triangle
    b = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    return np.einsum("ij,ijk->ik", b, gather(tri, f)), f
