"""The lattice's pole caps made even on the surface (morph/pole_caps.py)."""

import numpy as np

from morph.lattice import lattice_faces, unit_points
from morph.pole_caps import MIN_APEX_DEG, cap_extent, even_pole_caps
from morph.report import triangle_angles
from morph.spherical import sphere_flips


def _apex_deg(positions, pole, ring):
    d = positions[ring] - positions[pole]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", d, np.roll(d, -1, axis=0)), -1, 1)))


def test_a_stretched_pole_fan_gets_even_apex_angles_again():
    """The map is a 4:1 stretch across the pole axis (a prolate tip seen end on): on the surface the
    fans' apex angles spread from under 1 to over 10 degrees. After the correction every apex angle is
    at least MIN_APEX_DEG less a tenth, the grid does not fold on the sphere, the rings keep their
    latitudes, points beyond the corrected rings do not move, and fewer triangles are under 2 degrees."""
    rows, cols = 64, 128
    faces = lattice_faces(rows, cols)
    stretch = np.diag([4.0, 1.0, 1.0])         # the pole axis is y: x is across it

    def place(q):
        return q @ stretch

    q = unit_points(rows, cols)
    n = rows * cols
    north, south = np.arange(cols), (rows - 1) * cols + np.arange(cols)
    before = _apex_deg(place(q), n, north)
    assert before.min() < 1.0 and before.max() > 10.0
    q2, stats = even_pole_caps(q, place(q), rows, cols, faces)
    assert stats["north"]["applied"] and stats["south"]["applied"], stats
    for pole, ring in ((n, north), (n + 1, south)):
        apex = _apex_deg(place(q2), pole, ring)
        assert apex.min() >= MIN_APEX_DEG - 0.1, apex.min()
    assert not sphere_flips(q2, faces).any()
    assert np.allclose(q2[:, 1], q[:, 1])                        # latitudes kept
    far = sum(cap_extent(rows))
    assert np.array_equal(q2[far * cols:(rows - far) * cols], q[far * cols:(rows - far) * cols])
    thin = lambda qq: int((triangle_angles(place(qq), faces).min(axis=1) < 2.0).sum())   # noqa: E731
    assert thin(q2) < thin(q), (thin(q2), thin(q))


def test_a_refused_correction_is_tried_at_half_and_a_quarter():
    """Where ``accept`` refuses the whole correction, half of it is tried, then a quarter: the north fan
    here takes the half (its apex angles end between the uncorrected and the fully corrected ones), the
    south one none (every trial refused: left exactly as it was)."""
    rows, cols = 64, 128
    faces = lattice_faces(rows, cols)
    stretch = np.diag([4.0, 1.0, 1.0])
    q = unit_points(rows, cols)
    n = rows * cols
    north, south = np.arange(cols), (rows - 1) * cols + np.arange(cols)
    tried = []

    def accept(trial):
        moved = np.flatnonzero((trial != q).any(axis=1))
        north_side = moved.max() < n // 2
        tried.append("north" if north_side else "south")
        return north_side and tried.count("north") == 2     # the north's second trial only

    full, _ = even_pole_caps(q, q @ stretch, rows, cols, faces)
    half, stats = even_pole_caps(q, q @ stretch, rows, cols, faces, accept)
    assert stats["north"]["applied"] == 0.5 and stats["south"]["applied"] == 0.0, stats
    assert tried == ["north", "north", "south", "south", "south"], tried
    assert np.array_equal(half[south], q[south]) and np.array_equal(half[n // 2:], q[n // 2:])
    least = lambda qq: _apex_deg(qq @ stretch, n, north).min()   # noqa: E731
    assert least(q) < least(half) < least(full), (least(q), least(half), least(full))


def test_an_even_fan_is_left_as_it_is():
    """On the identity map (the unfitted lattice) the fans are even already: nothing moves."""
    rows, cols = 16, 32
    q = unit_points(rows, cols)
    q2, stats = even_pole_caps(q, q.copy(), rows, cols, lattice_faces(rows, cols))
    assert np.allclose(q2, q, atol=1e-12), np.abs(q2 - q).max()


def test_the_caps_scale_with_the_rows_and_never_meet():
    assert cap_extent(64) == (10, 16)
    for rows in range(2, 200):
        full, fade = cap_extent(rows)
        assert full >= 1 and fade >= 0 and full + fade <= max(1, rows // 2), rows
