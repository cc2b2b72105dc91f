"""The exact closest-point index, the point location on a spherical map and the scatter sum, against
brute force and NumPy."""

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
    # the point, face and barycentrics agree with each other
    on = np.einsum("ij,ijk->ik", got.bary, vertices[faces[got.face]])
    np.testing.assert_allclose(on, got.point, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(got.point - queries, axis=1), got.distance, atol=1e-12)
    # without the proof, an upper bound that is exact for most
    rough = index.query(queries, k=4, exact=False).distance
    assert (rough >= want - 1e-12).all()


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
