"""Refinement on shapes that are not in the repository (issue: faithful approximations of hard shapes,
"build for the class of shape, not for the test set"). Each shape is built here from a formula
(deterministic, no data) as one closed genus-0 triangle mesh of about 8-12k triangles, and fitted whole at
64x128 like ``bench_refine.py``; the same table, against the tier of its kind:

* star-like: a sphere with smooth bumps, a head-like egg with a nose and two ears, a fish with a tail
  and a dorsal fin (thin across, and thinner still: the refinement's second try from the progressive
  embedding, ``morph.refine.FAR_SAMPLE``);
* concave, overhanging or with limbs: a thick-walled vessel (its inside too), a mushroom (a cap
  overhanging its stem), a dumbbell (two balls joined by a thin bar: a waist), a six-armed jack (limbs).

    MORPH_ASSETS=../shared/meshes .venv/bin/python benchmarks/bench_refine_synthetic.py
"""

from __future__ import annotations

import numpy as np

from bench_refine import HARD_LIMITS, STAR_LIMITS, figures, method_label, verdict  # benchmarks/bench_refine.py


def sphere_grid(rows: int = 64, cols: int = 96):
    """Polar angle, azimuth and triangles of a closed lat-long sphere mesh (two poles, outward)."""
    from morph.lattice import lattice_faces

    theta = np.pi * (np.arange(rows) + 1) / (rows + 1)
    phi = 2 * np.pi * np.arange(cols) / cols
    t, p = np.meshgrid(theta, phi, indexing="ij")
    return np.r_[t.ravel(), 0.0, np.pi], np.r_[p.ravel(), 0.0, 0.0], lattice_faces(rows, cols)


def radial(r_of) -> tuple:
    """A star-shaped mesh: the unit direction ``(theta, phi)`` scaled by ``r_of(direction)``."""
    t, p, f = sphere_grid()
    d = np.stack([np.sin(t) * np.cos(p), np.cos(t), np.sin(t) * np.sin(p)], axis=1)
    return d * r_of(d)[:, None], f


def revolved(s_to_ry) -> tuple:
    """A surface of revolution about +Y: ``s_to_ry(s)`` gives radius and height along a profile from the
    bottom pole (``s`` = 0) to the top pole (``s`` = 1)."""
    t, p, f = sphere_grid(96, 96)
    r, y = s_to_ry(t / np.pi)
    return np.stack([r * np.cos(p), y, r * np.sin(p)], axis=1), f


def polyline(points):
    """A profile through ``points`` (radius, height), by arc length."""
    pts = np.asarray(points, dtype=np.float64)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    at = np.r_[0.0, np.cumsum(seg)] / seg.sum()

    def f(s):
        # s = 0 is the top pole of the lattice-style grid (theta = 0), so the profile runs top -> bottom
        return np.interp(s, at, pts[:, 0]), np.interp(s, at, pts[:, 1])
    return f


def shapes() -> list:
    rng = np.random.default_rng(7)
    axes = rng.normal(size=(6, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    amp = rng.uniform(0.05, 0.12, 6)
    bumps = lambda d: 1 + sum(a * np.exp(-8 * (1 - d @ x)) for a, x in zip(amp, axes))       # noqa: E731
    ear = lambda d, x: 0.25 * np.exp(-40 * (1 - d @ x))                                      # noqa: E731
    head = lambda d: (np.sqrt(1 / ((d[:, 0] / 0.8) ** 2 + (d[:, 1] / 1.0) ** 2 + (d[:, 2] / 0.9) ** 2))  # noqa: E731
                      + 0.3 * np.exp(-30 * (1 - d @ np.array([0.0, 0.0, 1.0])))
                      + ear(d, np.array([1.0, 0.0, 0.0])) + ear(d, np.array([-1.0, 0.0, 0.0])))
    def fish(k):     # fins of width about 1/sqrt(k) across (z)
        def r(d):
            thin = np.exp(-k * d[:, 2] ** 2)
            return (1 / np.sqrt((d[:, 0] / 1.0) ** 2 + (d[:, 1] / 0.55) ** 2 + (d[:, 2] / 0.4) ** 2)
                    + 0.9 * thin * np.clip(-d[:, 0], 0, 1) ** 12 + 0.35 * thin * np.clip(d[:, 1], 0, 1) ** 10)
        return r
    turn, _ = np.linalg.qr(rng.normal(size=(3, 3)))      # the arms off the grid's poles
    six = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64) @ turn
    jack = lambda d: 0.6 + 1.4 * np.max(np.clip(d @ six.T, 0, 1) ** 40, axis=1)              # noqa: E731
    # profiles from the top pole down; the vessel's "top pole" is the centre of its inner floor
    vessel = polyline([(0.0, 0.2), (0.85, 0.2), (0.85, 1.5), (1.0, 1.5), (1.0, 0.0), (0.0, 0.0)])
    mushroom = polyline([(0.0, 1.6), (0.8, 1.5), (1.2, 1.1), (1.0, 1.0), (0.3, 1.0), (0.3, 0.0), (0.0, 0.0)])
    dumbbell = polyline([(0.0, 3.0)] + [(np.sin(a), 2.0 + np.cos(a)) for a in np.linspace(0.1, 2.8, 12)]
                        + [(0.15, 1.02), (0.15, -0.02)]
                        + [(np.sin(a), -1.0 + np.cos(a)) for a in np.linspace(0.34, 3.04, 12)] + [(0.0, -2.0)])
    return [("star-like", "bumpy sphere", radial(bumps), STAR_LIMITS),
            ("star-like", "egg head, nose, ears", radial(head), STAR_LIMITS),
            ("star-like", "fish, fins", radial(fish(120.0)), STAR_LIMITS),
            ("star-like", "fish, thin fins", radial(fish(400.0)), STAR_LIMITS),
            ("concave/limbs", "thick vessel", revolved(vessel), HARD_LIMITS),
            ("concave/limbs", "mushroom", revolved(mushroom), HARD_LIMITS),
            ("concave/limbs", "dumbbell (waist)", revolved(dumbbell), HARD_LIMITS),
            ("concave/limbs", "six-armed jack", radial(jack), HARD_LIMITS)]


def main() -> None:
    from morph.fit import fit
    from morph.lattice import vertex_normals
    from morph.mesh_io import Material, SourceMesh
    from morph.report import fit_report
    from morph.settings import FitSettings
    from morph.spherical import is_sphere_like

    print(f"{'shape':22} {'tris':>6} {'chamf%':>7} {'haus%':>6} {'F@.5%':>6} {'nrm':>5} {'uncov':>6} {'flip':>5} "
          f"{'degen':>5} {'ang>=2':>6} {'ms':>6} method / thresholds")
    for tier, name, (v, f), limits in shapes():
        problem = is_sphere_like(f, len(v))
        assert problem is None, (name, problem)
        mesh = SourceMesh(path=name, vertices=v, faces=f, normals=vertex_normals(v, f), uv=None, vertex_colors=None,
                          face_colors=None, face_material=np.zeros(len(f), dtype=np.int64),
                          materials=(Material("grey", np.full(3, 0.5)),),
                          face_geometry=np.zeros(len(f), dtype=np.int64), geometry_names=(name,))
        res = fit(mesh, FitSettings(refine=True))
        rep = fit_report(mesh, res.lattice, res.stats)
        d, q, r = rep["distance"], rep["quality"], res.stats.refine
        print(f"{name[:22]:22} {len(f):6d} {figures(d, q, r)} {method_label(r)}  [{tier}] {verdict(d, q, limits, r, len(f))}",
              flush=True)


if __name__ == "__main__":
    main()
