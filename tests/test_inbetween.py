"""The in-between correction (morph/inbetween.py) on a lattice whose linear blend folds: a sphere
lattice and a copy whose northern cap is stretched by 1.2 along one tangent axis and turned about the
pole by 170 degrees, fading out over three rings. Blending a triangle with a copy turned that far and
stretched passes it through a degenerate shape (the blend of the identity and that map is singular
at some time), so the plain blend flips triangles at neither end."""

import numpy as np
import pytest

import morph.inbetween as inbetween
from morph.inbetween import _Blend, cached_path, untangle_path
from morph.lattice import lattice_faces, unit_points
from morph.part_morph import PartTrack, TrackPlayer
from morph.parts import PartFrame

ROWS, COLS = 16, 32


def _twisted_pair():
    a = unit_points(ROWS, COLS)
    b = a.copy()
    share = np.clip((6.0 - np.arange(ROWS)) / 3.0, 0.0, 1.0)      # rings 0-3 fully, fading to ring 6
    ring = b[:-2].reshape(ROWS, COLS, 3)
    for i in np.flatnonzero(share):
        turn, stretch = np.radians(170.0) * share[i], 1.2 ** share[i]
        x, z = ring[i, :, 0] * stretch, ring[i, :, 2] / stretch
        ring[i, :, 0], ring[i, :, 2] = np.cos(turn) * x - np.sin(turn) * z, np.sin(turn) * x + np.cos(turn) * z
        ring[i, :, 1] = np.sqrt(np.maximum(1.0 - ring[i, :, 0] ** 2 - ring[i, :, 2] ** 2, 0.0))
    b[:-2] = ring.reshape(-1, 3)
    return a, b, lattice_faces(ROWS, COLS)


def _flipped_between(blend, path, ends, times, exact=False):
    out = np.zeros(len(ends), bool)
    for t in times:
        p, w = blend.lerp(t), None
        if path is not None:
            rows, d, wr = path.exact(t) if exact else (path.rows, *path.at(t))
            p[rows] += d
            w = np.zeros(len(p))
            w[rows] = wr
        out |= blend.tests(p, t, w, folds=False)[0] & ~ends
    return out


def test_the_correction_unfolds_a_twisted_blend_and_vanishes_at_the_keyframes():
    a, b, faces = _twisted_pair()
    blend = _Blend(faces, a, b, a, b)          # unit-sphere points are their own normals
    ends = blend.tests(a, 0.0, folds=False)[0] | blend.tests(b, 1.0, folds=False)[0]   # left alone
    times = np.linspace(0.0, 1.0, 121)[1:-1]    # not the solver's sample times
    plain = _flipped_between(blend, None, ends, times)
    assert plain.sum() >= 20                    # the plain blend folds where neither end does
    path = untangle_path(faces, a, b, a, b)
    assert path is not None and path.stats["left_at_samples"] == 0
    assert _flipped_between(blend, path, ends, times).sum() == 0
    # checked at each frame's own time, a dense sweep stays untangled too, the same whatever came before
    dense = np.linspace(0.0, 1.0, 601)[1:-1]
    assert _flipped_between(blend, path, ends, dense, exact=True).sum() == 0
    t = float(dense[123])
    first = [np.copy(x) for x in path.exact(t)]       # (the path reuses its output arrays)
    path.exact(float(dense[7]))
    again = path.exact(t)
    assert all(np.array_equal(x, y) for x, y in zip(first, again))
    for t in (0.0, 1.0):                        # zero at the keyframes
        d, w = path.at(t)
        assert not d.any() and not w.any()
    # only the twisted cap (rings 0-6 and the pole) moves, and by little: the crumples' corners are
    # unfolded, not their surroundings smoothed
    assert np.all((path.rows < 7 * COLS) | (path.rows == ROWS * COLS))
    assert path.stats["max_offset_pct"] < 5.0


def test_a_blend_that_folds_nowhere_gets_no_correction():
    a, _, faces = _twisted_pair()
    assert untangle_path(faces, a, 1.5 * a, a, a) is None


def test_the_player_applies_the_correction_between_keyframes_only():
    a, b, faces = _twisted_pair()
    frame = PartFrame(np.zeros(3), np.eye(3), 1.0)
    track = PartTrack("cap", faces, (a, b), (np.ones_like(a), np.ones_like(b)), (a, b), (frame, frame), (True, True))
    plain, fixed = TrackPlayer([track], untangle=False), TrackPlayer([track])
    for u, want in ((0.0, a), (1.0, b)):
        assert np.array_equal(fixed.state(0, u)[0], want)
    p0 = plain.state(0, 0.5)[0].copy()
    p1 = fixed.state(0, 0.5)[0]
    path = fixed.paths[(0, 0)]
    moved = np.flatnonzero(np.abs(p1 - p0).max(axis=1) > 0)
    assert len(moved) > 0 and np.isin(moved, path.rows).all()
    # shading: mid-morph the player's normals turn toward the lattice's own where the path raises them
    nor = fixed.blend_geometric_normals()
    assert np.isfinite(nor).all() and np.allclose(np.linalg.norm(nor, axis=1), 1.0, atol=1e-5)


def test_a_solved_correction_is_kept_for_the_next_render_node(tmp_path, monkeypatch):
    a, b, faces = _twisted_pair()
    first = cached_path(tmp_path, faces, a, b, a, b)
    files = list(tmp_path.glob("inbetween-*.npz"))
    assert len(files) == 1

    def no_solve(*args, **kwargs):
        raise AssertionError("solved again")

    monkeypatch.setattr(inbetween, "untangle_path", no_solve)
    again = cached_path(tmp_path, faces, a, b, a, b)
    assert again.stats["cached"] and np.array_equal(again.rows, first.rows)
    assert np.array_equal(again.offsets, first.offsets) and np.array_equal(again.times, first.times)
    t = 0.437
    assert all(np.array_equal(x, y) for x, y in zip(again.exact(t), first.exact(t)))
    # other lattices are another entry; a damaged entry is solved again
    with pytest.raises(AssertionError, match="solved again"):
        cached_path(tmp_path, faces, a, 1.01 * b, a, b)
    files[0].write_bytes(b"not an npz")
    with pytest.raises(AssertionError, match="solved again"):
        cached_path(tmp_path, faces, a, b, a, b)


def test_unfolding_turns_a_crumpled_triangle_by_a_short_move_and_stays_bounded():
    from morph.inbetween import MARGIN, _Repair

    up = np.array([[0.0, 0.0, 1.0]] * 3)
    # wound clockwise seen from +z: it faces down, against the shading normal +z
    p = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    before = p.copy()
    _Repair._unfold(p, np.array([[0, 1, 2]]), up)
    g = np.cross(p[1] - p[0], p[2] - p[0])
    edges = sum(np.sum((p[i] - p[j]) ** 2) for i, j in ((0, 1), (1, 2), (2, 0))) / 3.0
    assert g[2] >= 0.9 * MARGIN * edges            # turned to face +z, to about the bound
    assert np.linalg.norm(p - before, axis=1).max() < 1.0     # by less than an edge
    # a triangle standing along the normal has no gradient there: its corners stay finite and near
    p = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 2.0]]) + 1e-12 * np.arange(9).reshape(3, 3)
    _Repair._unfold(p, np.array([[0, 1, 2]]), up)
    assert np.isfinite(p).all() and np.abs(p).max() < 10.0
