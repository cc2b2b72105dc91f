"""Fitting the ellipsoid lattice to a source mesh: the paper's automatic deformation (section 3.2),
arc division (Fig. 5) and manual correction (section 3.3).

Stage 1, as the paper says, for every row slice:

1. a *reference point*: by default the mean of the slice's lattice points (a point on the ellipsoid's
   axis); the poles use the ellipsoid's centre; settable per slice (``[[fit.reference]]``) or per arc
   (``[[fit.arc]]``);
2. the *search line* from each lattice point toward its reference point;
3. the intersection with the source **nearest the lattice point's current position**: one ray from the
   point toward the reference point (up to it) and, unless the ellipsoid provably contains the source
   and the reference points (then nothing can lie behind the point), one away from it, all in one
   batch; the nearer hit wins (paper Fig. 4);
4. attributes at the hit (:mod:`morph.attributes`).

Then, in order:

5. **automatic arc division** (Fig. 5, :func:`auto_arc_division`): a slice with points that got no
   destination gets reference points placed inside the loops of the source's cross-section, or, failing
   that, is split into ``k = 2 .. max_arcs`` equal arcs with their own reference points; the first
   division that gives every missing point a destination is kept (else the best). Points that already
   had a destination keep it;
6. explicit destinations from the settings (Fig. 7);
7. points still without a destination: position and attributes interpolated from neighbouring hits
   (harmonic interpolation over the lattice graph, the paper's rule), flagged ``interpolated``;
8. pins (Fig. 6): the lattice point moves exactly onto the feature point; lattice points within
   ``radius`` rings follow with a raised-cosine weight of their graph distance, so the pin blends into
   its neighbours; moved neighbours take the attributes of their closest source point;
9. optionally the refinement stage (:mod:`morph.refine`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .attributes import attributes_at
from .closest import ClosestPointIndex
from .lattice import (STATUS_ARC, STATUS_DESTINATION, STATUS_HIT, STATUS_INTERPOLATED, STATUS_MISS,
                      STATUS_PINNED, CASE_NONE, Ellipsoid, Lattice, ellipsoid_points,
                      lattice_faces, lattice_graph, rotation_for_up, rotation_from_euler_deg, vertex_normals)
from .mesh_io import SourceMesh
from .settings import FitSettings


@dataclass
class FitStats:
    """What a fit measured on the way, for the report."""

    hit_rate_initial: float = 0.0
    hit_rate_after_arcs: float = 0.0
    hit_rate_final: float = 0.0
    arc_rows: dict = field(default_factory=dict)   # row -> number of arcs chosen automatically
    rays: int = 0
    timings_ms: dict = field(default_factory=dict)
    refine: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)


@dataclass(frozen=True, eq=False)
class FitResult:
    lattice: Lattice
    stats: FitStats


def make_caster(mesh: SourceMesh, kind: str = "mitsuba"):
    """The ray caster over ``mesh``: ``"mitsuba"`` (default) or the NumPy reference ``"numpy"``."""
    if kind == "numpy":
        from .raycast_numpy import NumpyRayCaster
        return NumpyRayCaster(mesh.vertices, mesh.faces)
    from .raycast import MitsubaRayCaster
    return MitsubaRayCaster(mesh.vertices, mesh.faces)


def choose_ellipsoid(mesh: SourceMesh, s: FitSettings) -> Ellipsoid:
    """The lattice's ellipsoid from the settings (see :mod:`morph.lattice` for the automatic rule)."""
    rot = rotation_from_euler_deg(s.rotation) if s.rotation is not None else rotation_for_up(s.up)
    return Ellipsoid.circumscribing(mesh.vertices, rot, s.margin,
                                    None if s.center is None else np.array(s.center),
                                    None if s.radii is None else np.array(s.radii), rows=s.rows)


def default_references(points: np.ndarray, rows: int, cols: int, center: np.ndarray) -> np.ndarray:
    """Per-point reference: the mean of its row slice's points; the poles use the ellipsoid centre."""
    ring = points[: rows * cols].reshape(rows, cols, 3)
    ref = np.repeat(ring.mean(axis=1, keepdims=True), cols, axis=1).reshape(-1, 3)
    return np.concatenate([ref, [center, center]])


def cast_search_lines(caster, points: np.ndarray, refs: np.ndarray, both_ways: bool = True):
    """Nearest intersection of each search line (point -> reference) with the source.

    Returns ``(t, face, bary)``, ``face = -1`` where neither direction hits. One batch: a ray toward
    the reference (up to it) and, if ``both_ways``, one away from it. When the lattice point lies on an
    ellipsoid that contains the whole source and the reference point is inside that ellipsoid, the ray
    away from the reference leaves the (convex) ellipsoid at once and cannot hit, so the caller may skip
    it."""
    d = refs - points
    length = np.linalg.norm(d, axis=1)
    d = d / np.maximum(length, 1e-300)[:, None]
    n = len(points)
    if not both_ways:
        hits = caster.intersect(points, d, length)
        return np.where(hits.face >= 0, hits.t, np.nan), hits.face, hits.bary
    hits = caster.intersect(np.concatenate([points, points]), np.concatenate([d, -d]),
                            np.concatenate([length, np.full(n, np.inf)]))
    t = hits.t.reshape(2, n)
    pick = np.argmin(t, axis=0)                       # nearer of forward / backward
    idx = pick * n + np.arange(n)
    face = hits.face[idx]
    return np.where(face >= 0, np.where(pick == 0, 1.0, -1.0) * hits.t[idx], np.nan), face, hits.bary[idx]


def _arc_labels(cols: int, k: int, offset: float) -> np.ndarray:
    """Arc label ``(cols,)`` of each column for ``k`` equal arcs starting at ``offset`` arcs."""
    shift = int(round(offset * cols / k))
    return (((np.arange(cols) + shift) % cols) * k) // cols


def _division_candidates(points, r, cols, max_arcs, inside, equal_arcs: bool, center):
    """Candidate divisions of row slice ``r``: ``[(arcs, per-column reference (cols, 3)), ...]`` in order
    of preference (see :func:`auto_arc_division`)."""
    ring = points[r * cols:(r + 1) * cols]
    out = []
    if not equal_arcs:
        if not len(inside):
            # the slice's plane misses the model (a cap above or below it): aim at the ellipsoid's centre,
            # like the poles, instead of along the plane
            out.append((1, np.broadcast_to(center, (cols, 3))))
        for q in inside:
            out.append((1, np.broadcast_to(q, (cols, 3))))
        if len(inside) > 1:
            nearest = np.argmin(np.linalg.norm(ring[:, None] - inside[None], axis=2), axis=1)
            out.append((int((nearest != np.roll(nearest, 1)).sum()) or 1, inside[nearest]))
        return out
    for k in range(2, max_arcs + 1):
        for off in (0.0, 0.5):
            lab = _arc_labels(cols, k, off)
            sums = np.zeros((k, 3))
            np.add.at(sums, lab, ring)
            mean = sums / np.bincount(lab, minlength=k)[:, None]
            out.append((k, mean[lab]))
            if len(inside):
                out.append((k, inside[np.argmin(np.linalg.norm(mean[:, None] - inside[None], axis=2), axis=1)][lab]))
    return out


def auto_arc_division(caster, cutter, points, refs, face, rows, cols, max_arcs, manual_rows, ellipsoid,
                      both_ways=True):
    """Paper Fig. 5, automatic. For each slice with points that got no destination, candidate
    divisions are cast in batches, in this order of preference:

    1. one reference point per slice at an inside point of each loop of the source's cross-section
       (:mod:`morph.slices`), and each point toward the nearest such inside point (arcs = runs of equal
       reference); for a slice whose plane misses the model (a cap above or below it) the ellipsoid's
       centre, as for the poles; one batch for all slices;
    2. only for slices that (1) did not complete: ``k = 2 .. max_arcs`` equal arcs (two phase offsets),
       each arc's reference the mean of its lattice points (the paper's rule on an arc) or the inside
       point nearest to that mean; one more batch.

    The first division (in that order) that gives every missing point a destination is kept, else the
    first within 2% of the most (a grazing ray more or less must not switch a whole slice to another
    division); points that had a destination keep it. Returns ``(refs, face, t, bary, rescued_mask, arcs_per_row, rays)``."""
    ring_face = face[: rows * cols].reshape(rows, cols)
    missing_rows = [r for r in range(rows) if (ring_face[r] < 0).any() and r not in manual_rows]
    heights = [float(((points[r * cols] - ellipsoid.center) @ ellipsoid.world_from_local)[1]) for r in missing_rows]
    loops = cutter.inside_points_many(heights) if cutter is not None and missing_rows else [[] for _ in missing_rows]
    inside = {r: np.array(q).reshape(-1, 3) for r, q in zip(missing_rows, loops)}
    out_refs, out_face = refs.copy(), face.copy()
    out_t = np.full(len(face), np.nan)
    out_b = np.zeros((len(face), 3))
    new = np.zeros(len(face), dtype=bool)
    arc_rows: dict = {}
    rays = 0
    todo = missing_rows
    for equal_arcs in (False, True):
        configs = [(r, k, ref) for r in todo
                   for k, ref in _division_candidates(points, r, cols, max_arcs, inside[r], equal_arcs, ellipsoid.center)]
        if not configs:
            continue
        origins = np.concatenate([points[r * cols:(r + 1) * cols] for r, _, _ in configs])
        t, f, b = cast_search_lines(caster, origins, np.concatenate([ref for _, _, ref in configs]), both_ways)
        rays += (2 if both_ways else 1) * len(origins)
        f = f.reshape(len(configs), cols)
        t = t.reshape(len(configs), cols)
        b = b.reshape(len(configs), cols, 3)
        gains = ((f >= 0) & (ring_face[[r for r, _, _ in configs]] < 0)).sum(axis=1)
        top: dict = {}
        for ci, (r, _, _) in enumerate(configs):
            top[r] = max(top.get(r, 0), int(gains[ci]))
        chosen: dict = {}
        for ci, (r, k, _) in enumerate(configs):      # the first division that completes the slice ...
            if r not in chosen and gains[ci] == int((ring_face[r] < 0).sum()):
                chosen[r] = ci
        for ci, (r, k, _) in enumerate(configs):      # ... else the first within 2% of the best
            if r not in chosen and top[r] > 0 and gains[ci] >= 0.98 * top[r]:
                chosen[r] = ci
        for r, ci in chosen.items():
            previous = arc_rows.get(r)
            if previous is not None and previous[0] >= gains[ci]:
                continue
            arc_rows[r] = (int(gains[ci]), configs[ci][1], configs[ci][2], f[ci], t[ci], b[ci])
        todo = [r for r in todo if r not in arc_rows or arc_rows[r][0] < int((ring_face[r] < 0).sum())]
        if not todo:
            break
    for r, (gain, k, ref, f, t, b) in arc_rows.items():
        cols_ok = np.flatnonzero((ring_face[r] < 0) & (f >= 0))
        idx = r * cols + cols_ok
        out_refs[idx] = ref[cols_ok]
        out_face[idx] = f[cols_ok]
        out_t[idx] = t[cols_ok]
        out_b[idx] = b[cols_ok]
        new[idx] = True
    return out_refs, out_face, out_t, out_b, new, {int(r): int(v[1]) for r, v in arc_rows.items()}, rays


def harmonic_fill(values: np.ndarray, known: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """Fill unknown rows of ``values`` ``(n, d)`` with the harmonic interpolation of the known ones over
    the lattice graph (each unknown = mean of its neighbours). Unknowns with no path to a known point
    keep their values."""
    from scipy.sparse.csgraph import connected_components
    from scipy.sparse.linalg import spsolve

    unknown = ~known
    if not unknown.any() or not known.any():
        return values.copy()
    a, lap = lattice_graph(rows, cols)
    # unknowns whose component (within the unknowns plus their known border) has no known point stay
    sub = a[unknown][:, unknown]
    _, comp = connected_components(sub, directed=False)
    touches = np.asarray(a[unknown][:, known].sum(axis=1)).ravel() > 0
    solvable_comp = np.unique(comp[touches])
    u = np.flatnonzero(unknown)[np.isin(comp, solvable_comp)]
    out = values.copy()
    if len(u):
        rhs = -(lap[u] @ np.where(known[:, None], values, 0.0))
        sol = spsolve(lap[u][:, u].tocsc(), rhs)
        out[u] = sol.reshape(len(u), -1)
    return out


def _graph_distance(rows: int, cols: int, source: int, limit: int) -> np.ndarray:
    """Hop distance ``(n,)`` from ``source`` over the lattice graph (``limit + 1`` beyond ``limit``)."""
    from scipy.sparse.csgraph import dijkstra

    d = dijkstra(lattice_graph(rows, cols)[0], unweighted=True, indices=source, limit=limit + 0.5)
    return np.where(np.isfinite(d), d, limit + 1)


def fit(mesh: SourceMesh, settings: FitSettings | None = None) -> FitResult:
    """Fit the lattice of ``settings`` to ``mesh``: stage 1 (the paper) and, if enabled, the refinement,
    both in the lattice's own frame (:mod:`morph.fit_frame`: a turned, moved, scaled copy of the source
    with its frame turned the same way gets the same lattice, turned, moved and scaled)."""
    from .fit_frame import FitFrame

    s = settings or FitSettings()
    frame = FitFrame.of(choose_ellipsoid(mesh, s))
    local = frame.mesh(mesh)
    result = _fit_in_frame(local, frame.settings(s))
    return FitResult(frame.lattice(result.lattice, local, mesh), result.stats)


def _fit_in_frame(mesh: SourceMesh, s: FitSettings) -> FitResult:
    """:func:`fit` on the source as it is (in the lattice's frame)."""
    stats = FitStats()
    t_start = time.perf_counter()
    rows, cols = s.rows, s.cols
    caster = make_caster(mesh)
    closest = None
    stats.timings_ms["build"] = float(getattr(caster, "build_ms", 0.0))

    ellipsoid = choose_ellipsoid(mesh, s)
    outside = int((~ellipsoid.contains(mesh.vertices)).sum())
    if outside:
        stats.warnings.append(f"the given ellipsoid leaves {outside} source vertices outside; the paper's "
                              "lattice circumscribes the model")
    points = ellipsoid_points(ellipsoid, rows, cols)
    n = len(points)
    refs = default_references(points, rows, cols, ellipsoid.center)
    for r in s.reference:
        refs[r.row * cols:(r.row + 1) * cols] = r.point
    manual_rows = set()
    for a in s.arc:
        c0, c1 = a.cols
        span = np.arange(c0, c1 + 1) if c1 >= c0 else np.r_[np.arange(c0, cols), np.arange(0, c1 + 1)]
        refs[a.row * cols + span] = a.point
        manual_rows.add(a.row)

    # stage 1: one batch of search lines (paper 3.2, steps 1-3)
    t_rays = time.perf_counter()
    # user reference points may lie outside the ellipsoid, or the ellipsoid may not contain the source:
    # then the backward rays are needed too
    both_ways = bool(outside) or not ellipsoid.contains(refs).all()
    t, face, bary = cast_search_lines(caster, points, refs, both_ways)
    stats.rays = (2 if both_ways else 1) * n
    status = np.where(face >= 0, STATUS_HIT, STATUS_MISS).astype(np.int8)
    if manual_rows:
        for r in manual_rows:
            sl = slice(r * cols, (r + 1) * cols)
            status[sl] = np.where(face[sl] >= 0, STATUS_ARC, STATUS_MISS)
    stats.hit_rate_initial = float((face >= 0).mean())

    # arc division (Fig. 5)
    if s.auto_arcs and (face[: rows * cols] < 0).any():
        from .slices import SliceCutter
        cutter = SliceCutter(mesh, ellipsoid.center, ellipsoid.world_from_local)
        refs, face, t_arc, b_arc, new, stats.arc_rows, extra = auto_arc_division(
            caster, cutter, points, refs, face, rows, cols, s.max_arcs, manual_rows, ellipsoid, both_ways)
        t = np.where(new, t_arc, t)
        bary = np.where(new[:, None], b_arc, bary)
        status[new] = STATUS_ARC
        stats.rays += extra
    stats.timings_ms["rays"] = (time.perf_counter() - t_rays) * 1e3
    stats.hit_rate_after_arcs = float((face >= 0).mean())

    t_attr = time.perf_counter()
    hit = face >= 0
    direction = refs - points
    direction /= np.maximum(np.linalg.norm(direction, axis=1), 1e-300)[:, None]
    positions = points.copy()
    # the hit point from the face and barycentrics (exactly on the source, not float32 ray arithmetic)
    positions[hit] = np.einsum("kj,kjd->kd", bary[hit], mesh.vertices[mesh.faces[face[hit]]])
    normals = np.zeros((n, 3))
    colors = np.zeros((n, 3))
    uv = np.full((n, 2), np.nan)
    case = np.full(n, CASE_NONE, dtype=np.int8)
    material = np.full(n, -1, dtype=np.int64)

    def put(idx, f, b):
        at = attributes_at(mesh, f, b, s.vertex_average)
        normals[idx], colors[idx], uv[idx], case[idx], material[idx] = (
            at.normals, at.colors, at.uv, at.case, at.material)

    if hit.any():
        put(np.flatnonzero(hit), face[hit], bary[hit])

    def closest_index():
        nonlocal closest
        if closest is None:
            closest = ClosestPointIndex(mesh.vertices, mesh.faces)
        return closest

    # explicit destinations (paper Fig. 7)
    for dst in s.destination:
        i = dst.index[0] * cols + dst.index[1]
        c = closest_index().query(np.array([dst.point]))
        positions[i] = c.point[0] if dst.on_surface else np.array(dst.point)
        face[i], bary[i] = c.face[0], c.bary[0]
        put(np.array([i]), c.face, c.bary)
        status[i] = STATUS_DESTINATION

    # no destination: interpolate from neighbouring hits (paper 3.3)
    known = face >= 0
    if not known.all():
        missing = ~known
        # one solve for positions, colours, normals and UVs together
        stacked = harmonic_fill(np.hstack([positions, colors, normals, np.nan_to_num(uv)]), known, rows, cols)
        positions, colors, normals = stacked[:, 0:3], stacked[:, 3:6], stacked[:, 6:9]
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
        if mesh.uv is not None:
            uv = stacked[:, 9:11]
        status[missing] = STATUS_INTERPOLATED
        case[missing] = CASE_NONE
    stats.hit_rate_final = float((status != STATUS_MISS).mean())

    # pins (paper Fig. 6)
    for pin in s.pin:
        i = pin.index[0] * cols + pin.index[1]
        target = np.array(pin.point, dtype=np.float64)
        c = closest_index().query(target[None])
        if pin.on_surface:
            target = c.point[0]
        delta = target - positions[i]
        hop = _graph_distance(rows, cols, i, pin.radius)
        near = np.flatnonzero(hop <= pin.radius)
        weight = 0.5 * (1 + np.cos(np.pi * hop[near] / (pin.radius + 1)))
        positions[near] += weight[:, None] * delta
        positions[i] = target
        others = near[near != i]
        if len(others):
            cc = closest_index().query(positions[others])
            put(others, cc.face, cc.bary)
        put(np.array([i]), c.face, c.bary)
        face[i], bary[i] = c.face[0], c.bary[0]
        status[i] = STATUS_PINNED
    stats.timings_ms["attributes"] = (time.perf_counter() - t_attr) * 1e3

    lattice = Lattice(rows=rows, cols=cols, positions=positions, normals=normals, colors=colors, uv=uv,
                      status=status, color_case=case, face=face, bary=bary, reference=refs,
                      material=material, ellipsoid=ellipsoid)
    if s.refine:
        from .refine import refine
        t_ref = time.perf_counter()
        lattice, stats.refine = refine(mesh, lattice, s, closest_index(), caster)
        stats.refine["time_ms"] = (time.perf_counter() - t_ref) * 1e3
        stats.timings_ms["refine"] = stats.refine["time_ms"]
    if s.normals == "lattice":
        lattice = lattice.replace(normals=vertex_normals(lattice.positions, lattice_faces(rows, cols)))
    stats.timings_ms["total"] = (time.perf_counter() - t_start) * 1e3
    return FitResult(lattice, stats)
