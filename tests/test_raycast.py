"""The Mitsuba caster and the NumPy reference caster agree on random rays."""

import numpy as np

from morph.mesh_io import load_mesh
from morph.raycast import MitsubaRayCaster
from morph.raycast_numpy import NumpyRayCaster


def test_mitsuba_and_numpy_casters_agree(assets):
    mesh = load_mesh(assets / "keenan_crane/spot/spot_control_mesh.obj")
    diag = mesh.diagonal
    rng = np.random.default_rng(7)
    lo, hi = mesh.bounds
    center = 0.5 * (lo + hi)
    n = 4000
    origins = center + rng.normal(size=(n, 3)) * diag
    # half aimed at the mesh (mostly hits), half random (mostly misses)
    aim = lo + rng.random((n, 3)) * (hi - lo)
    directions = np.where(np.arange(n)[:, None] % 2 == 0, aim - origins, rng.normal(size=(n, 3)))
    maxt = np.where(np.arange(n) % 3 == 0, 0.7 * diag, np.inf)
    a = MitsubaRayCaster(mesh.vertices, mesh.faces).intersect(origins, directions, maxt)
    b = NumpyRayCaster(mesh.vertices, mesh.faces).intersect(origins, directions, maxt)
    assert 0.2 < b.hit.mean() < 0.8  # both cases well represented
    same = a.hit == b.hit
    # disagreements may only be grazing rays (float32 vs float64 at a triangle edge or at maxt)
    for i in np.flatnonzero(~same):
        h = a if a.hit[i] else b
        grazing_edge = h.bary[i].min() < 1e-4
        at_maxt = np.isfinite(maxt[i]) and abs(h.t[i] - maxt[i]) < 1e-5 * diag
        assert grazing_edge or at_maxt, f"ray {i}: mitsuba hit={a.hit[i]} numpy hit={b.hit[i]}"
    assert same.mean() > 0.999
    both = a.hit & b.hit
    assert np.abs(a.t[both] - b.t[both]).max() < 1e-5 * diag
    same_face = both & (a.face == b.face)
    assert same_face.sum() > 0.99 * both.sum()
    assert np.abs(a.bary[same_face] - b.bary[same_face]).max() < 1e-4
