import numpy as np
import pytest

from morph.errors import MorphInputError
from morph.interpolate import Keyframe, blend
from morph.timeline import EASINGS, Timeline, ease

SLOPES = {"linear": (1, 1), "smoothstep": (0, 0), "ease_in": (0, 3), "ease_out": (3, 0), "ease_in_out": (0, 0)}


@pytest.mark.parametrize("name", EASINGS)
def test_easing_end_points_and_monotone(name):
    t = np.linspace(0, 1, 201)
    u = ease(name, t, (0.42, 0.0, 0.58, 1.0))
    assert u[0] == pytest.approx(0, abs=1e-12) and u[-1] == pytest.approx(1, abs=1e-12)
    assert (np.diff(u) >= -1e-12).all()


@pytest.mark.parametrize("name", sorted(SLOPES))
def test_easing_derivatives_at_the_ends(name):
    h = 1e-6
    d0 = (ease(name, h) - ease(name, 0.0)) / h
    d1 = (ease(name, 1.0) - ease(name, 1.0 - h)) / h
    assert d0 == pytest.approx(SLOPES[name][0], abs=1e-4)
    assert d1 == pytest.approx(SLOPES[name][1], abs=1e-4)


def test_cubic_bezier_matches_its_definition():
    # (0, 0, 1, 1) is the identity; the CSS 'ease-in-out' (0.42, 0, 0.58, 1) has zero end slopes
    t = np.linspace(0, 1, 11)
    assert np.allclose(ease("cubic_bezier", t, (0.0, 0.0, 1.0, 1.0)), t, atol=1e-9)
    h = 1e-5
    assert ease("cubic_bezier", h, (0.42, 0, 0.58, 1)) / h < 1e-3


def test_timeline_holds_keyframes_and_counts_frames():
    tl = Timeline(3, frames_per_segment=12, hold=2)
    assert tl.frame_count == 3 * 2 + 2 * 11
    shown = [tl.at(f).keyframe for f in range(1, tl.frame_count + 1)]
    assert shown[:2] == [0, 0] and shown[-2:] == [2, 2] and shown.count(1) == 2
    times = [tl.at(f).morph_time for f in range(1, tl.frame_count + 1)]
    assert times[0] == 0.0 and times[-1] == 2.0 and (np.diff(times) >= 0).all()
    with pytest.raises(MorphInputError, match="outside the timeline"):
        tl.at(tl.frame_count + 1)


def test_blend_reproduces_keyframes_exactly():
    rng = np.random.default_rng(0)
    a = Keyframe(rng.normal(size=(50, 3)), rng.random((50, 3)), rng.normal(size=(50, 3)), np.zeros(3), 2.0)
    b = Keyframe(rng.normal(size=(50, 3)), rng.random((50, 3)), rng.normal(size=(50, 3)), np.ones(3), 8.0)
    p0, c0, _ = blend(a, b, 0.0)
    p1, c1, _ = blend(a, b, 1.0)
    assert np.array_equal(p0, a.local * 2.0) and np.array_equal(c0, a.colors)
    assert np.array_equal(p1, b.local * 8.0 + 1.0) and np.array_equal(c1, b.colors)
    # scale is geometric at the midpoint, translation linear
    pm, _, nm = blend(a, b, 0.5)
    lm, _, _ = blend(a, b, 0.5, place=False)
    assert np.allclose(pm, lm * 4.0 + 0.5)
    assert np.allclose(np.linalg.norm(nm, axis=1), 1.0)
