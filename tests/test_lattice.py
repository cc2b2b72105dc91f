import numpy as np
import pytest

from morph.errors import MorphInputError
from morph.lattice import (Ellipsoid, check_resolution, ellipsoid_points, flat_index, lattice_edges,
                           lattice_faces, rotation_for_up, rotation_from_euler_deg)
from morph.report import face_quality


@pytest.mark.parametrize("rows,cols", [(2, 3), (8, 16), (64, 128)])
def test_topology_is_a_closed_sphere(rows, cols):
    f = lattice_faces(rows, cols)
    n = rows * cols + 2
    assert f.shape == (2 * rows * cols, 3)
    assert n - len(lattice_edges(rows, cols)) + len(f) == 2  # Euler characteristic of a sphere
    # every edge shared by exactly two faces, in opposite directions (consistent winding)
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    assert len(np.unique(directed, axis=0)) == len(directed)
    assert {tuple(e) for e in directed} == {tuple(e[::-1]) for e in directed}


def test_winding_is_outward_and_no_degenerate_faces():
    e = Ellipsoid(np.array([1.0, 2.0, 3.0]), np.array([2.0, 1.0, 0.5]), rotation_from_euler_deg([10, 20, 30]))
    p = ellipsoid_points(e, 64, 128)
    t = p[lattice_faces(64, 128)] - e.center
    volume = np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6
    assert 0.98 * (4 / 3 * np.pi * 2 * 1 * 0.5) < volume < 4 / 3 * np.pi * 2 * 1 * 0.5
    assert face_quality(p, lattice_faces(64, 128), 4.0)["degenerate"] == 0
    sphere = ellipsoid_points(Ellipsoid(np.zeros(3), np.ones(3)), 64, 128)
    q = face_quality(sphere, lattice_faces(64, 128), 2.0)
    # the unfitted lat-long lattice is at ~2.8 degrees next to its poles (360/128)
    assert 2.7 < q["min_angle_deg"]["min"] < 2.9


def test_circumscribing_contains_every_vertex_and_first_ring_is_inside_height(assets):
    rng = np.random.default_rng(3)
    for _ in range(20):
        v = rng.normal(size=(500, 3)) * rng.uniform(0.1, 5, size=3) + rng.normal(size=3)
        rot = rotation_from_euler_deg(rng.uniform(-180, 180, size=3))
        e = Ellipsoid.circumscribing(v, rot, rows=64)
        assert e.contains(v).all()
        p = ellipsoid_points(e, 64, 128)
        assert e.contains(p * 0.999 + e.center * 0.001).all()


def test_up_axis_frames_are_rotations():
    for up in ("x", "y", "z", "-x", "-y", "-z"):
        r = rotation_for_up(up)
        assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1.0)
    assert np.allclose(rotation_for_up("y"), np.eye(3))
    assert np.allclose(rotation_for_up("z")[:, 1], [0, 0, 1])


def test_bad_resolutions_and_indices():
    for rows, cols in [(1, 8), (8, 2), (5000, 8), (8, 9000), (2.5, 8), (True, 8)]:
        with pytest.raises(MorphInputError):
            check_resolution(rows, cols)
    assert flat_index(4, 8, [1, 2]) == 10
    assert flat_index(4, 8, "north") == 32 and flat_index(4, 8, "south") == 33
    with pytest.raises(MorphInputError, match="outside"):
        flat_index(4, 8, [4, 0])
