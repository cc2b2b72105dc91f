"""The stretch relaxation of maps onto the sphere (morph.sphere_stretch), which balances the progressive
embedding's map where a limb is squeezed."""

from __future__ import annotations

import numpy as np

from morph.sphere_stretch import StretchEnergy, _star_energy, _star_gradient, colouring, relax_stretch
from morph.spherical import cross, face_areas, normalise, sphere_flips


def _ellipsoid(radii, subdivisions=3):
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions)
    return np.asarray(sphere.vertices) * radii, np.asarray(sphere.faces), np.asarray(sphere.vertices)


def _worst_served(s, v, f, share=0.01):
    """log(share of the sphere / share of the surface) below which ``share`` of the surface's area lies."""
    a_s, a_v = face_areas(s, f), face_areas(v, f)
    ratio = np.log((a_s / a_s.sum()) / (a_v / a_v.sum()))
    order = np.argsort(ratio)
    return float(ratio[order][np.searchsorted(np.cumsum(a_v[order]) / a_v.sum(), share)])


def test_the_stretch_gradient_is_the_derivative_of_the_energy():
    rng = np.random.default_rng(0)
    x, b, c = (normalise(np.array([0.0, 0, 1]) + 0.3 * rng.normal(size=(50, 3))) for _ in range(3))
    swap = (x * cross(b, c)).sum(axis=1) < 0
    b[swap], c[swap] = c[swap].copy(), b[swap].copy()
    l2, w = rng.uniform(0.5, 2.0, size=(50, 3)), rng.uniform(0.1, 1.0, 50)
    e, g, _ = _star_gradient(x, b, c, cross(b, c), l2, w)
    assert np.isfinite(e).all()
    h = 1e-6
    for d in range(3):
        step = np.zeros(3)
        step[d] = h
        up = _star_energy(x + step, b, c, cross(b, c), l2, w)[0]
        down = _star_energy(x - step, b, c, cross(b, c), l2, w)[0]
        assert np.allclose(g[:, d], (up - down) / (2 * h), rtol=1e-5, atol=1e-9 * np.abs(g).max())


def test_the_colouring_moves_no_two_corners_of_a_face_at_once():
    _, f, s = _ellipsoid([1, 1, 1], 2)
    sets = colouring(f, len(s))
    colour = np.full(len(s), -1)
    for k, ids in enumerate(sets):
        assert (colour[ids] == -1).all()
        colour[ids] = k
    assert (colour >= 0).all()
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    assert (colour[edges[:, 0]] != colour[edges[:, 1]]).all()
    # greedy: no more sets than the largest degree plus one (the random-priority sets it replaced were
    # not bounded so: their last ones held a vertex or two each)
    degree = np.bincount(np.unique(np.sort(edges, axis=1), axis=0).ravel(), minlength=len(s))
    assert len(sets) <= degree.max() + 1


def test_stretch_relaxation_gives_a_squeezed_region_back_its_share_of_the_sphere():
    """A coarse sphere (80 faces) mapped onto itself through a Mobius transformation that squeezes one
    side into a small cap (its worst-served 1% of the area gets e^-3.4 of its share of the sphere). Each
    sweep lowers the energy and folds nothing; eight sweeps bring the map near the identity, the least
    stretched map of a sphere onto itself."""
    from morph.spherical import _mobius

    v, f, identity = _ellipsoid([1.0, 1.0, 1.0], 1)
    s = _mobius(identity, np.array([0.0, 0.0, 0.8]))
    energy = StretchEnergy(v, f)
    assert _worst_served(s, v, f) < -3.0
    for _ in range(8):
        nxt = relax_stretch(s, f, v, sweeps=1)
        assert not sphere_flips(nxt, f).any()
        assert energy.faces(nxt).sum() < energy.faces(s).sum()
        s = nxt
    assert np.allclose(np.linalg.norm(s, axis=1), 1.0)
    assert energy.faces(s).sum() < 1.5 * energy.faces(identity).sum()
    assert _worst_served(s, v, f) > -1.5
