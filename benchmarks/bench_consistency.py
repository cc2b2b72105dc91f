"""Layout consistency benchmark (issue: faithful approximations of hard shapes): each mesh of the issue's
two tiers is fitted at 64x128, then a copy turned by (20, -35, 50) degrees and scaled 2.5 times is fitted
with the lattice frame turned the same way. Prints, per mesh, how far the copy's lattice is from the
turned and scaled lattice (in % of the diagonal): largest, 99th percentile, and the share of points
farther than the issue's 0.1%, for the paper's stage and the refined fit, and which map the refinement
used. ``tests/test_fit.py`` asserts the criterion on spot.

    MORPH_ASSETS=../shared/meshes .venv/bin/python benchmarks/bench_consistency.py [MESH ...]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from assets import ASSETS  # benchmarks/assets.py
from bench_refine import HARD, STAR

#: the issue's criterion: the two lattices agree to this share of the diagonal at every point
LIMIT = 1e-3
ANGLES_DEG = (20.0, -35.0, 50.0)
SCALE = 2.5


def euler_xyz_deg(r: np.ndarray) -> tuple[float, float, float]:
    """XYZ Euler angles (degrees) of the rotation ``r = Rz Ry Rx`` (the settings' ``rotation``)."""
    ay = np.arcsin(-r[2, 0])
    ax = np.arctan2(r[2, 1], r[2, 2])
    az = np.arctan2(r[1, 0], r[0, 0])
    return tuple(float(x) for x in np.degrees([ax, ay, az]))


def main(names: list[str]) -> None:
    from morph.fit import fit
    from morph.lattice import rotation_from_euler_deg
    from morph.mesh_io import SourceMesh, load_mesh
    from morph.settings import FitSettings

    rot = rotation_from_euler_deg(list(ANGLES_DEG))
    print(f"{'mesh':24} {'stage':8} {'max%':>7} {'p99%':>7} {'>0.1%':>7}  map")
    for name in names:
        mesh = load_mesh(ASSETS / name)
        moved = SourceMesh(**{**mesh.__dict__, "vertices": SCALE * mesh.vertices @ rot.T,
                              "normals": mesh.normals @ rot.T})
        for refine in (False, True):
            a = fit(mesh, FitSettings(refine=refine))
            b = fit(moved, FitSettings(refine=refine, rotation=euler_xyz_deg(rot)))
            err = np.linalg.norm(SCALE * a.lattice.positions @ rot.T - b.lattice.positions, axis=1) / moved.diagonal
            method = ""
            if refine:
                r = a.stats.refine
                method = "envelope" if "why_not_spherical" in r else (
                    "progressive" if "progressive" in r["method"] else "conformal")
            print(f"{Path(name).stem:24} {'refined' if refine else 'paper':8} "
                  f"{100 * err.max():7.3f} {100 * np.percentile(err, 99):7.3f} {(err > LIMIT).mean():7.3f}  {method}",
                  flush=True)


if __name__ == "__main__":
    main(sys.argv[1:] or STAR + HARD)
