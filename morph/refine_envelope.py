"""Refinement of the envelope (stage 2 for sources that are not one closed genus-0 body: several bodies,
holes, handles, non-manifold edges), see :mod:`morph.refine` for the choice.

Why this method. The paper's search lines cannot reach the inside of a bowl, the underside of an
overhang or the gap between legs (its Fig. 7-8, section 5.2 (2)); the stage-1 lattice then bridges
those regions with long triangles between hits. Projection onto the nearest surface point alone
(Blender's Shrinkwrap "nearest surface point", Kobbelt et al.'s shrink-wrapping projection step) keeps
the bridges, because nothing pulls the lattice into regions that no lattice point is near. We use the
template-fitting scheme of non-rigid ICP (Amberg et al. 2007, "Optimal step nonrigid ICP") with a
two-sided data term, on the stage-1 lattice as the template:

* **data, lattice -> source**: each lattice point wants to be at its nearest source sample whose normal
  faces the same way (projected onto that sample's tangent plane);
* **data, source -> lattice**: every source sample (dense, uniform by area, fixed seed, weighted by the
  surface's curvature) is given to its nearest lattice point facing the same way; each point is also
  pulled toward the centroid of its samples, i.e. one Lloyd step of a centroidal Voronoi tessellation
  on the surface: a point bridging a gap owns the samples in the gap and is drawn into it, a clump
  shares its samples and spreads, and cells shrink where the curvature (the detail) is;
* **stiffness**: a membrane term ``alpha * |L v|^2`` (uniform Laplacian of the lattice graph) keeps the
  lattice smooth and its triangles even; ``alpha`` decreases over a fixed schedule (stiff first, then
  free), which is what lets the lattice move far without tearing;
* each step is one sparse linear solve ``(W + alpha L^T L) v = W t`` (conjugate gradients from the
  current positions); at the end every point goes to its exact closest source point (kept off it where
  that would make a degenerate triangle), and takes that point's attributes with the fit's rules;
* **untangling**: while the lattice is still stiff (``alpha >= 1``), after each solve the corners of
  folded faces (normal opposite to the source's) and their neighbours are relaxed toward their
  neighbours' mean, so the sheets stage 1 folded over (cap rows, grazing hits) open up before the
  low-stiffness solves bring back the detail.

Topology never changes; the start is the stage-1 lattice, so the layout is the paper's (the same
lattice index on corresponding regions of different models); every step is invariant under rotating and
scaling the source together with the lattice frame.

Known limits (measured by ``benchmarks/bench_refine.py``): not every fold is untangled, so the flipped
face count is not zero, and regions that the envelope hides (between bodies, inside a handle) stay
uncovered; the report says how much.
"""

from __future__ import annotations

import time

import numpy as np

from .attributes import attributes_at
from .closest import ClosestPointIndex, sample_surface
from .lattice import STATUS_REFINED, Lattice, lattice_edges, lattice_faces, lattice_graph, vertex_normals
from .spherical import corner_sum, cross, gather, row_norm, scatter_sum

#: stiffness schedule of the membrane term (relative to the data weight), two solves each
SCHEDULE = (30.0, 10.0, 3.0, 1.0, 0.3, 0.1)
SOLVES_PER_STEP = 2
LLOYD_WEIGHT = 0.5      # weight of the cell-centroid pull relative to the projection, per expected sample
CANDIDATES = 8          # nearest neighbours searched for a compatible normal
UNTANGLE_PASSES = 2     # fold-relaxation passes after each solve ...
UNTANGLE_UNTIL = 1.0    # ... while the stiffness is at least this (later solves recover the detail)


def _face_curvature(mesh) -> np.ndarray:
    """Per-face curvature proxy ``(m,)``: mean angle (radians) between the face normal and its vertex
    normals. Dimensionless, so invariant under scaling."""
    fn = mesh.face_normals()
    vn = mesh.normals[mesh.faces]
    return np.arccos(np.clip(np.einsum("fd,fkd->fk", fn, vn), -1, 1)).mean(axis=1)


def _first_compatible(cand_normals: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Index of the first candidate whose normal faces like ``normals`` (-1 if none)."""
    ok = np.einsum("qkd,qd->qk", cand_normals, normals) > 0.0
    return np.where(ok.any(axis=1), np.argmax(ok, axis=1), -1)


def _neighbour_mean(points: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Mean of each point's neighbours on the lattice graph ``(n, 3)``."""
    acc = scatter_sum(edges.T.ravel(), np.concatenate([gather(points, edges[:, 1]), gather(points, edges[:, 0])]), len(points))
    deg = np.bincount(edges.ravel(), minlength=len(points))[:, None]
    return acc / np.maximum(deg, 1)


def _flipped(v, faces, sn, tree_s):
    """Faces whose normal opposes the source normal at the nearest sample of their centroid."""
    t = gather(v, faces)
    n = cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    _, j = tree_s.query(corner_sum(t) / 3)
    # clearly folded only (cosine below -0.2): a near-zero test would make the result chaotic
    length = np.maximum(row_norm(n), 1e-300)
    return np.einsum("ij,ij->i", n, gather(sn, j)) / length < -0.2


def _untangle(v, faces, edges, sn, tree_s, passes: int):
    """Relax the corners of folded faces (and their neighbours) toward their neighbours' mean."""
    for _ in range(passes):
        flip = _flipped(v, faces, sn, tree_s)
        if not flip.any():
            break
        mask = np.zeros(len(v), dtype=bool)
        mask[faces[flip]] = True
        grow = mask.copy()
        grow[edges[mask[edges[:, 0]], 1]] = True
        grow[edges[mask[edges[:, 1]], 0]] = True
        idx = np.flatnonzero(grow)
        for _ in range(3):
            v[idx] = _neighbour_mean(v, edges)[idx]
    return v


def _membrane(rows: int, cols: int):
    """``L^T L`` of the lattice's uniform Laplacian ``L = I - D^-1 A`` (rows sum to 0)."""
    from scipy.sparse import diags

    adj = lattice_graph(rows, cols)[0]
    deg = np.asarray(adj.sum(axis=1)).ravel()
    lap = (diags(np.ones(len(deg))) - diags(1.0 / deg) @ adj).tocsr()
    return (lap.T @ lap).tocsr()


def refine_envelope(mesh, lattice: Lattice, settings, closest: ClosestPointIndex | None = None,
                    samples: int | None = None, seed: int = 0):
    """Refine ``lattice`` onto ``mesh``'s envelope; returns ``(new lattice, stats dict)``."""
    from scipy.sparse import diags
    from scipy.sparse.linalg import cg
    from scipy.spatial import cKDTree

    t0 = time.perf_counter()
    faces = lattice_faces(lattice.rows, lattice.cols)
    n = lattice.n_points
    ns = samples or 2 * n
    valid = mesh.face_areas() > 0
    pts, sf = sample_surface(mesh.vertices, mesh.faces[valid], ns, seed=seed)
    sf = np.flatnonzero(valid)[sf]
    sn = mesh.face_normals()[sf]
    curv = _face_curvature(mesh)[sf]
    weight = np.minimum(1.0 + 4.0 * curv / max(float(np.percentile(curv, 90)), 1e-9), 5.0)
    tree_s = cKDTree(pts)
    edges = lattice_edges(lattice.rows, lattice.cols)
    reg = _membrane(lattice.rows, lattice.cols)
    expected = ns / n
    schedule = SCHEDULE if settings.refine_iterations else ()
    steps = [a for a in schedule for _ in range(SOLVES_PER_STEP)][: settings.refine_iterations]
    v = lattice.positions.copy()
    empty = []
    for alpha in steps:
        ln = vertex_normals(v, faces)
        # lattice -> source: nearest compatible sample, onto its tangent plane
        _, cs = tree_s.query(v, k=CANDIDATES)
        j = cs[np.arange(n), np.maximum(_first_compatible(gather(sn, cs), ln), 0)]
        snj = gather(sn, j)
        proj = v - snj * np.einsum("ij,ij->i", v - gather(pts, j), snj)[:, None]
        # source -> lattice: samples to the nearest compatible lattice point; cell centroids
        _, cand = cKDTree(v).query(pts, k=CANDIDATES)
        first = _first_compatible(gather(ln, cand), sn)
        has = first >= 0
        owner = cand[np.flatnonzero(has), first[has]]
        w = weight[has]
        acc = scatter_sum(owner, pts[has] * w[:, None], n)
        mass = np.bincount(owner, weights=w, minlength=n)
        centroid = acc / np.maximum(mass, 1e-300)[:, None]
        # only the normal part of the pull: it reaches into gaps; a tangential pull would push the crowded
        # points next to the poles across each other, so the tangential spacing is left to the membrane
        centroid = v + ln * np.einsum("ij,ij->i", centroid - v, ln)[:, None]
        c = LLOYD_WEIGHT * mass / expected
        target = (proj + c[:, None] * centroid) / (1 + c)[:, None]
        wd = 1 + c
        a_mat = (diags(wd) + alpha * reg).tocsr()
        rhs = wd[:, None] * target
        v = np.stack([cg(a_mat, rhs[:, d], x0=v[:, d], rtol=1e-5, maxiter=50)[0] for d in range(3)], axis=1)
        empty.append(float((mass == 0).mean()))
        if alpha >= UNTANGLE_UNTIL:   # while the lattice is still stiff: unfold what stage 1 folded
            v = _untangle(v, faces, edges, sn, tree_s, passes=UNTANGLE_PASSES)
    closest = closest or ClosestPointIndex(mesh.vertices, mesh.faces)
    c = closest.query(v)
    out_pos = c.point.copy()
    # keep points off the surface where snapping them would collapse a triangle
    from .report import degenerate_faces
    bad = degenerate_faces(out_pos, faces, mesh.diagonal)
    if bad.any():
        idx = np.unique(faces[bad])
        out_pos[idx] = v[idx]
    for _ in range(20):  # still collapsed: relax those corners toward their neighbours' mean
        bad = degenerate_faces(out_pos, faces, mesh.diagonal)
        if not bad.any():
            break
        idx = np.unique(faces[bad])
        out_pos[idx] += 0.5 * (_neighbour_mean(out_pos, edges)[idx] - out_pos[idx])
    off = np.flatnonzero(np.any(out_pos != c.point, axis=1))
    face, bary = c.face.copy(), c.bary.copy()
    if len(off):  # points kept off the surface take the attributes of their own closest point
        c2 = closest.query(out_pos[off])
        face[off], bary[off] = c2.face, c2.bary
    at = attributes_at(mesh, face, bary, settings.vertex_average)
    out = lattice.replace(positions=out_pos, normals=at.normals, colors=at.colors, uv=at.uv,
                          status=np.full(n, STATUS_REFINED, dtype=np.int8), color_case=at.case,
                          face=face, bary=bary, material=at.material)
    return out, {"method": "two-sided non-rigid ICP with Lloyd pull and membrane stiffness schedule",
                 "iterations": len(steps), "samples": ns, "stiffness": list(steps),
                 "empty_cells_last": empty[-1] if empty else None,
                 "time_ms": (time.perf_counter() - t0) * 1e3}
