"""The exact closest-point index, the point location on a spherical map, the scatter sum and the other
fast kernels of the refinement, against brute force and NumPy."""

import numpy as np
import trimesh

from morph.closest import ClosestPointIndex, point_triangle
from morph.spherical import locate, normalise


def _brute_distance(queries, vertices, faces):
    t = vertices[faces]
    q = np.repeat(queries, len(faces), axis=0)
    tt = np.tile(t, (len(queries), 1, 1))
    pt, _ = point_triangle(q, tt[:, 0], tt[:, 1], tt[:, 2])
    return np.linalg.norm(pt - q, axis=1).reshape(len(queries), len(faces)).min(axis=1)


def test_closest_points_are_exact_on_a_mesh_of_big_and_small_faces():
    # an icosahedron (big faces, split into many sites each) with one face split finely and a long
    # sliver: the index names a face several times among the nearest sites
    ico = trimesh.creation.icosahedron()
    v, f = np.asarray(ico.vertices, dtype=float), np.asarray(ico.faces)
    fine = trimesh.creation.icosphere(subdivisions=3)
    v2 = np.asarray(fine.vertices) * 0.3 + [2.5, 0, 0]
    sliver = np.array([[-3.0, -2, 0], [3.0, -2, 0], [0.0, -2.01, 0.001]])
    vertices = np.vstack([v, v2, sliver])
    faces = np.vstack([f, np.asarray(fine.faces) + len(v), np.array([[0, 1, 2]]) + len(v) + len(v2)])
    rng = np.random.default_rng(7)
    queries = np.vstack([rng.normal(size=(300, 3)) * 1.5, rng.normal(size=(100, 3)) * 0.05 + [2.5, 0, 0],
                         vertices[faces].mean(axis=1)[::7] + rng.normal(size=(len(faces[::7]), 3)) * 1e-3])
    index = ClosestPointIndex(vertices, faces)
    got = index.query(queries)
    want = _brute_distance(queries, vertices, faces)
    np.testing.assert_allclose(got.distance, want, rtol=0, atol=1e-12)
    # bigger sites (fewer of them, as for the refinement's coverage checks): the same exact answers
    coarse = ClosestPointIndex(vertices, faces, site_percentile=99.5)
    assert len(coarse.owner) < len(index.owner)
    np.testing.assert_allclose(coarse.query(queries).distance, want, rtol=0, atol=1e-12)
    # the point, face and barycentrics agree with each other
    on = np.einsum("ij,ijk->ik", got.bary, vertices[faces[got.face]])
    np.testing.assert_allclose(on, got.point, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(got.point - queries, axis=1), got.distance, atol=1e-12)
    # without the proof, an upper bound that is exact for most
    rough = index.query(queries, k=4, exact=False).distance
    assert (rough >= want - 1e-12).all()
    # exact within a distance, and past it for sure beyond it (the coverage checks' question)
    for within in (0.01, 0.2):
        near = coarse.query(queries, within=within).distance
        inside = want <= within
        assert 0 < inside.sum() < len(want)
        np.testing.assert_allclose(near[inside], want[inside], rtol=0, atol=1e-12)
        assert (near[~inside] > within).all() and (near >= want - 1e-12).all()
        # the same answers from the ball of sites (and where it holds more than k sites, from query)
        for k in (256, 8):
            ball = coarse.distance_within(queries, within, k=k)
            np.testing.assert_array_equal(ball[inside], near[inside])
            assert (ball[~inside] > within).all()
    # whether the nearest sites' bound is within a distance (the coverage checks' first question): the
    # bound's own answers, on both indexes
    for idx in (index, coarse):
        for k in (8, 4):
            rough = idx.query(queries, k=k, exact=False).distance
            for within in (0.001, 0.01, 0.2):
                np.testing.assert_array_equal(idx.bound_within(queries, within, k=k), rough <= within)


def test_whether_a_point_is_within_reach_is_decided_by_more_than_its_nearest_site():
    """``bound_within`` answers as the nearest sites' bound does where the triangle of the nearest site
    is not the nearest triangle: points just above a big triangle, far from its sites, with a small
    triangle whose centre is nearer to them than those sites but whose surface is not."""
    big = np.array([[0.0, 0, 0], [100, 0, 0], [0, 100, 0]])
    rng = np.random.default_rng(3)
    xy = rng.uniform(5.0, 40.0, size=(40, 2))
    queries = np.column_stack([xy, np.full(40, 0.05)])
    small = queries[:, None] + np.array([[0.0, 0, 0.15], [0.01, 0, 0.15], [0, 0.01, 0.15]])
    vertices = np.vstack([big, small.reshape(-1, 3)])
    faces = np.vstack([[[0, 1, 2]], 3 + np.arange(120).reshape(40, 3)])
    index = ClosestPointIndex(vertices, faces)
    first = index.query(queries, k=1, exact=False).distance
    rough = index.query(queries, k=8, exact=False).distance
    got = index.bound_within(queries, 0.1, k=8)
    np.testing.assert_array_equal(got, rough <= 0.1)
    assert got.all() and not (first <= 0.1).all()     # (the nearest site's triangle alone would say no)


def test_large_queries_on_several_threads_give_one_threads_answers(monkeypatch):
    import morph.closest as closest

    sphere = trimesh.creation.icosphere(subdivisions=4)
    v, f = np.asarray(sphere.vertices, dtype=float), np.asarray(sphere.faces)
    queries = np.random.default_rng(3).normal(size=(3 * closest.PARALLEL_QUERIES, 3))
    index = ClosestPointIndex(v, f)
    monkeypatch.setenv("MORPH_THREADS", "2")
    many = index.query(queries)
    monkeypatch.setattr(closest, "PARALLEL_QUERIES", 10 * len(queries))     # (every query on one thread)
    one = index.query(queries)
    for a, b in ((many.face, one.face), (many.bary, one.bary), (many.distance, one.distance)):
        assert np.array_equal(a, b)
    np.testing.assert_allclose(one.distance[:50], _brute_distance(queries[:50], v, f), rtol=0, atol=1e-12)


def test_locate_finds_the_face_that_contains_each_direction():
    sphere = trimesh.creation.icosphere(subdivisions=2)
    s, f = normalise(np.asarray(sphere.vertices, dtype=float)), np.asarray(sphere.faces)
    rng = np.random.default_rng(3)
    q = normalise(rng.normal(size=(2000, 3)))
    face, bary = locate(s, f, q)
    assert (bary >= -1e-9).all()
    np.testing.assert_allclose(bary.sum(axis=1), 1, atol=1e-12)
    # the barycentric point lies on the ray of the direction (central projection)
    p = np.einsum("ij,ijk->ik", bary, s[f[face]])
    np.testing.assert_allclose(normalise(p), q, atol=1e-9)


def test_locate_with_the_faces_rays_hit_gives_the_searchs_answers():
    """The refinement's hints (the map's face a ray from the centre hits, Mitsuba) change nothing: the
    same faces and barycentrics, bit for bit, for directions inside faces, on edges and at vertices,
    and with wrong or missing hints."""
    from morph.raycast import MitsubaRayCaster

    sphere = trimesh.creation.icosphere(subdivisions=3)
    rng = np.random.default_rng(4)
    s = normalise(np.asarray(sphere.vertices, dtype=float) + 0.02 * rng.normal(size=sphere.vertices.shape))
    f = np.asarray(sphere.faces)
    t = s[f[rng.integers(0, len(f), 300)]]
    w = rng.random((300, 1))
    q = normalise(np.concatenate([rng.normal(size=(3000, 3)),
                                  w * t[:, 0] + (1 - w) * t[:, 1],        # on edges
                                  s[rng.integers(0, len(s), 100)]]))     # at vertices
    hint = MitsubaRayCaster(s, f).intersect(np.zeros_like(q), q).face
    assert (hint >= 0).mean() > 0.99      # (a float32 ray through a vertex may slip between faces)
    want = locate(s, f, q)
    for h in (hint, np.where(rng.random(len(q)) < 0.2, -1, hint), rng.integers(0, len(f), len(q))):
        got = locate(s, f, q, hint=h)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])


def test_scatter_sum_is_add_at_bit_for_bit():
    from morph.spherical import scatter_sum

    rng = np.random.default_rng(5)
    index = rng.integers(0, 50, size=3000)
    values = rng.normal(size=(3000, 3)) * 10.0 ** rng.integers(-8, 8, size=(3000, 1))
    want = np.zeros((50, 3))
    np.add.at(want, index, values)
    assert np.array_equal(scatter_sum(index, values, 50), want)
    want1 = np.zeros(50)
    np.add.at(want1, index, values[:, 0])
    assert np.array_equal(scatter_sum(index, values[:, 0], 50), want1)


def test_the_fast_kernels_give_the_slow_ones_answers_bit_for_bit():
    # the refinement's lattices are compared bit for bit across speed-ups (md5): these kernels promise it
    from morph.report import min_angles, triangle_angles
    from morph.spherical import _in_triangle, _in_triangles, corner_max, corner_min, corner_sum, dot3, gather, sorted_unique

    rng = np.random.default_rng(11)
    points = rng.normal(size=(3000, 3)) * 10.0 ** rng.uniform(-3, 3, size=(3000, 1))
    points[::5] = points[1::5] + 1e-9 * rng.normal(size=points[1::5].shape)     # slivers
    faces = rng.integers(0, len(points), size=(6000, 3))
    faces[::13, 2] = faces[::13, 1]                                                # degenerate
    assert np.array_equal(min_angles(points, faces), triangle_angles(points, faces).min(axis=1), equal_nan=True)
    # (below COLUMNS_FROM faces the row-wise path: the same values)
    assert np.array_equal(min_angles(points, faces[:100]), min_angles(points, faces)[:100], equal_nan=True)
    assert np.array_equal(triangle_angles(points, faces[:100]), triangle_angles(points, faces)[:100], equal_nan=True)
    # the interior angles from the two vectors out of each corner, as the report had them
    t = points[faces]
    by_corner = []
    for i in range(3):
        a, b = t[:, (i + 1) % 3] - t[:, i], t[:, (i + 2) % 3] - t[:, i]
        cos = np.einsum("ij,ij->i", a, b) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)
        by_corner.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    assert np.array_equal(triangle_angles(points, faces), np.stack(by_corner, axis=1), equal_nan=True)
    assert np.array_equal(corner_sum(t), t.sum(axis=1)) and np.array_equal(corner_sum(t) / 3, t.mean(axis=1))
    cos = np.einsum("kjd,kjd->kj", t, t[:, ::-1]) - 1.0
    cos[:3] = np.nan
    assert np.array_equal(corner_min(cos), cos.min(axis=-1), equal_nan=True)
    assert np.array_equal(corner_max(cos), cos.max(axis=-1), equal_nan=True)
    assert np.array_equal(gather(points, faces), points[faces])
    assert np.array_equal(dot3(t, t[:, ::-1]), (t * t[:, ::-1]).sum(axis=-1))
    for x in (faces, faces[:1, :1], faces[:0], rng.integers(-5, 5, size=50), np.array([3, 3, 3])):
        assert np.array_equal(sorted_unique(x), np.unique(x))
    # folds on the sphere, with tiny, flat and degenerate triangles among them: np.cross and einsum's answers
    from morph.spherical import sphere_flips_of

    on_sphere = normalise(rng.normal(size=(4, 5000, 3, 3)))
    on_sphere[1] = normalise(on_sphere[1, :, :1] + 1e-7 * rng.normal(size=(5000, 3, 3)))
    on_sphere[2, :, 2] = on_sphere[2, :, 1]
    a, b, c = (on_sphere[..., k, :].reshape(-1, 3) for k in range(3))
    want = (np.einsum("ij,ij->i", np.cross(b - a, c - a), a + b + c) <= 0).reshape(4, 5000)
    assert 0.3 < want[0].mean() < 0.7 and want[2].all()
    assert np.array_equal(sphere_flips_of(on_sphere), want)
    # one candidate face per direction, inside or not (clamped)
    sphere = trimesh.creation.icosphere(subdivisions=2)
    s, f = normalise(np.asarray(sphere.vertices, dtype=float)), np.asarray(sphere.faces)
    face = rng.integers(0, len(f), size=4000)
    q = normalise(np.einsum("qk,qkd->qd", rng.dirichlet([1, 1, 1], size=4000) * 1.3 - 0.1, s[f[face]]))
    want, got = _in_triangles(s, f, q, face[:, None]), _in_triangle(s, f, q, face)
    assert 0.2 < want[2].mean() < 0.9
    assert all(np.array_equal(a, b) for a, b in zip(want, got))
    # several candidates: the first that contains the query, else the first one clamped
    cand = np.stack([rng.integers(0, len(f), size=4000), face, rng.integers(0, len(f), size=4000)], axis=1)
    picked, bary, ok = _in_triangles(s, f, q, cand)
    columns = [_in_triangle(s, f, q, cand[:, j]) for j in range(3)]
    first = np.argmax(np.stack([c[2] for c in columns], axis=1), axis=1)
    np.testing.assert_array_equal(ok, np.any([c[2] for c in columns], axis=0))
    j = np.where(ok, first, 0)
    np.testing.assert_array_equal(picked, cand[np.arange(4000), j])
    np.testing.assert_array_equal(bary, np.stack([c[1] for c in columns], axis=1)[np.arange(4000), j])


def test_the_stiffness_matrix_filled_in_through_its_pattern_is_scipys():
    from scipy.sparse import coo_matrix, diags

    from morph.spherical import _stiffness_pattern, cot_stiffness

    ico = trimesh.creation.icosphere(subdivisions=3)
    f = np.asarray(ico.faces)
    rng = np.random.default_rng(2)
    v = np.asarray(ico.vertices) * [1.0, 2.0, 0.5] + 0.01 * rng.normal(size=ico.vertices.shape)
    assert _stiffness_pattern(f, len(v)) is not None
    for clip, lo in ((1e3, None), (0.5, 0.0)):      # (the second clips weights to 0: SciPy builds that one)
        t = v[f]
        area2 = np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
        rows, cols, vals = [], [], []
        for k in range(3):
            i, j, o = f[:, (k + 1) % 3], f[:, (k + 2) % 3], f[:, k]
            w = 0.5 * np.clip(np.einsum("ij,ij->i", v[i] - v[o], v[j] - v[o]) / area2, -clip if lo is None else lo, clip)
            rows += [i, j]
            cols += [j, i]
            vals += [w, w]
        w = coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(len(v), len(v))).tocsr()
        want = (diags(np.asarray(w.sum(axis=1)).ravel()) - w).tocsr()
        got, _ = cot_stiffness(v, f, clip, lo)
        assert np.array_equal(got.indptr, want.indptr) and np.array_equal(got.indices, want.indices)
        assert np.array_equal(got.data, want.data)


def test_the_map_solver_refactors_one_pattern_and_solves_like_superlu():
    """The map's direct solver: the cached LDL^T factor, refactored for a new matrix of the same pattern,
    solves like SuperLU; a new pattern gets a new factor; a matrix with a zero pivot still gets solved
    (SuperLU), and each thread has its own factor."""
    import threading

    from scipy.sparse import diags
    from scipy.sparse.linalg import spsolve

    from morph import spherical
    from morph.spherical import _solver, cot_stiffness, vertex_mass

    ico = trimesh.creation.icosphere(subdivisions=3)
    f = np.asarray(ico.faces)
    rng = np.random.default_rng(3)
    rhs = rng.normal(size=(len(ico.vertices), 3))
    factors = []
    for scale in ([1.0, 2.0, 0.5], [1.5, 1.0, 1.0], [0.7, 1.0, 3.0]):
        v = np.asarray(ico.vertices) * scale
        k, area = cot_stiffness(v, f)
        a = (diags(vertex_mass(f, area, len(v))) + 0.2 * k).tocsc()
        x = _solver(a)(rhs)
        factors.append(spherical._FACTORS.factor)
        np.testing.assert_allclose(x, spsolve(a, rhs), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(a @ x[:, 0], rhs[:, 0], atol=1e-10)
    assert factors[0] is factors[1] is factors[2]          # refactored in place, not rebuilt
    small = (diags(np.arange(1.0, 5.0)) + 0.0).tocsc()     # another pattern: another factor
    np.testing.assert_allclose(_solver(small)(np.ones(4)), 1 / np.arange(1.0, 5.0))
    assert spherical._FACTORS.factor is not factors[0]
    seen = []
    worker = threading.Thread(target=lambda: (_solver(small)(np.ones(4)), seen.append(spherical._FACTORS.factor)))
    worker.start()
    worker.join()
    assert seen[0] is not None and seen[0] is not spherical._FACTORS.factor
    from scipy.sparse import csc_matrix
    zero_pivot = csc_matrix(np.array([[0.0, 1.0], [1.0, 0.0]]))     # (LDL^T without pivoting stops at 0)
    np.testing.assert_allclose(_solver(zero_pivot)(np.array([2.0, 3.0])), [3.0, 2.0])
    assert spherical._FACTORS.factor is None                        # (SuperLU solved it)


def test_the_shifted_systems_upper_triangle_is_scipys():
    """``shifted_upper``: the upper triangle of ``scale * k + diags(d)`` straight from ``k``'s rows is
    SciPy's ``triu`` of the sum, bit for bit, with the entries that sum to 0 dropped as SciPy drops them."""
    from scipy.sparse import diags, triu

    from morph.spherical import cot_stiffness, shifted_upper

    ico = trimesh.creation.icosphere(subdivisions=2)
    f = np.asarray(ico.faces)
    rng = np.random.default_rng(5)
    v = np.asarray(ico.vertices) * [1.0, 1.5, 0.7]
    k, _ = cot_stiffness(v, f, clip=0.3, lo=0.0)          # (weights clipped to 0: zero entries)
    d = rng.random(len(v))
    d[:5] = -k.diagonal()[:5] * 0.2                        # (diagonal entries that sum to 0)
    for scale in (1.0, 0.2):
        want = triu(scale * k + diags(d), format="csc")
        want.sort_indices()
        got = shifted_upper(k, d, scale)
        assert np.array_equal(got.indptr, want.indptr) and np.array_equal(got.indices, want.indices)
        assert np.array_equal(got.data, want.data)


def _row_wise_geometry(s, f, values, vel):
    """The row-wise formulas :class:`morph.face_geometry.FaceGeometry` replaced (areas, cotangents, the
    gradient of ``values``, the inversion step along ``vel``), as they were."""
    from morph.spherical import corner_sum, cross, gather, row_norm

    t = gather(s, f)
    n = cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    area2 = row_norm(n)
    cot = [np.einsum("ij,ij->i", t[:, (k + 1) % 3] - t[:, k], t[:, (k + 2) % 3] - t[:, k]) / np.maximum(area2, 1e-300)
           for k in range(3)]
    a2 = np.maximum(area2, 1e-300)
    g = np.zeros((len(f), 3))
    for k in range(3):
        g += values[f[:, k]][:, None] * cross(n / a2[:, None], t[:, (k + 2) % 3] - t[:, (k + 1) % 3])
    u = gather(vel, f)
    c = corner_sum(t)
    d1, d2 = u[:, 1] - u[:, 0], u[:, 2] - u[:, 0]
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    a0 = np.einsum("ij,ij->i", n, c)
    a1 = np.einsum("ij,ij->i", cross(e1, d2) + cross(d1, e2), c)
    a2q = np.einsum("ij,ij->i", cross(d1, d2), c)
    step = np.full(len(f), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = a1 * a1 - 4 * a2q * a0
        sq = np.sqrt(np.maximum(disc, 0))
        for r in ((-a1 - sq) / (2 * a2q), (-a1 + sq) / (2 * a2q)):
            step = np.where((disc >= 0) & (np.abs(a2q) > 1e-300) & (r > 0), np.minimum(step, r), step)
        r = -a0 / a1
        step = np.where((np.abs(a2q) <= 1e-300) & (a1 != 0) & (r > 0), np.minimum(step, r), step)
    return 0.5 * area2, cot, g / a2[:, None], step


def test_the_column_wise_face_geometry_gives_the_row_wise_formulas():
    # the map's density flow takes its areas, cotangents, gradients and inversion steps from one
    # FaceGeometry per iteration; the lattices were compared bit for bit across that change (md5 of all
    # 16 meshes). Here: the same values, bit for bit where the row-wise code had no einsum (whose order
    # of summation is NumPy's own), else to rounding
    from morph.face_geometry import FaceGeometry
    from morph.spherical import face_areas

    rng = np.random.default_rng(5)
    sphere = trimesh.creation.icosphere(subdivisions=3)
    s = normalise(np.asarray(sphere.vertices) + 0.05 * rng.normal(size=sphere.vertices.shape))
    f = np.asarray(sphere.faces)
    f = np.vstack([f, [[0, 0, 1]]])                                   # a face without area
    values, vel = rng.normal(size=len(s)), 0.3 * rng.normal(size=s.shape)
    geometry = FaceGeometry(s, f)
    area, cot, grad, step = _row_wise_geometry(s, f, values, vel)
    assert np.array_equal(geometry.areas(), area) and np.array_equal(face_areas(s, f), area)
    assert np.array_equal(face_areas(s, f[:100]), area[:100])       # (the row-wise path, under COLUMNS_FROM)
    assert area[-1] == 0 and (area[:-1] > 0).all()
    for got, want in zip(geometry.cotangents(), cot):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.stack(geometry.gradient(values), axis=1), grad, rtol=1e-12, atol=1e-12)
    got = geometry.inversion_steps(vel)
    assert np.array_equal(np.isinf(got), np.isinf(step)) and np.isfinite(step).mean() > 0.2
    np.testing.assert_allclose(got[np.isfinite(got)], step[np.isfinite(step)], rtol=1e-9)
    # a gradient is exact on a linear function: the plane's slope, in each face's plane
    slope = np.array([0.3, -1.2, 0.5])
    g = np.stack(geometry.gradient(s @ slope), axis=1)[:-1]
    n = np.stack(geometry.normal, axis=1)[:-1]
    n /= np.linalg.norm(n, axis=1)[:, None]
    np.testing.assert_allclose(g, slope - (n @ slope)[:, None] * n, atol=1e-9)
