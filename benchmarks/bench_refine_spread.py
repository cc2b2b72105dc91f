"""How much of the refinement benchmark is chance (issue: faithful approximations of hard shapes).

The refinement's flip repair and crease round take greedy, discrete choices, so a lattice frame turned
by half a degree (what a TD gets by nudging ``rotation``) can end with other flipped counts and normal
deviations. This fits each mesh of the issue's two tiers at 64x128 with the lattice frame turned by a
few small angles (``TURNS_DEG``, the first one the frame as chosen) and prints, per mesh and measure,
the smallest, median and largest figure over the turns, and in how many of them the issue's threshold
holds: a figure that holds in every turn is the method's, one that holds in some is luck.

    MORPH_ASSETS=../shared/meshes .venv/bin/python benchmarks/bench_refine_spread.py [--rings surface] [MESH_STEM ...]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from assets import ASSETS  # benchmarks/assets.py
from bench_refine import HARD, HARD_LIMITS, STAR, STAR_LIMITS

#: the lattice frame's turns (XYZ Euler angles, degrees, the settings' ``rotation``)
TURNS_DEG = ((0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (0.0, 0.5, 0.0), (0.0, 0.0, 0.5), (1.0, -1.0, 0.0))

#: (column, how to read it from a report, whether larger is better, the threshold's key in the limits)
MEASURES = (
    ("chamf%", lambda d, q: d["chamfer_pct"], False, "chamfer"),
    ("haus%", lambda d, q: d["hausdorff_pct"], False, "hausdorff"),
    ("F@.5%", lambda d, q: d["fscore_0.5pct"]["f"], True, "fscore"),
    ("nrm", lambda d, q: d["normal_deviation_deg"]["mean"], False, "normals"),
    ("flip", lambda d, q: q["flipped"], False, None),
    ("ang>=2", lambda d, q: q["share_min_angle_ge_2deg"], True, None),
)
#: the thresholds the limits tables leave out (the same for both tiers)
FIXED = {"flip": 0, "ang>=2": 0.99}


def holds(value: float, larger_better: bool, limit: float) -> bool:
    return value >= limit if larger_better else value <= limit


def main() -> None:
    from morph.fit import fit
    from morph.mesh_io import load_mesh
    from morph.report import fit_report
    from morph.settings import FitSettings

    args = sys.argv[1:]
    rings = "slices"
    if "--rings" in args:     # ([fit] rings: the paper's slices, the default, or "surface")
        at = args.index("--rings")
        rings, args = args[at + 1], args[:at] + args[at + 2:]
    wanted = set(args)
    print(f"[fit] rings = {rings!r}")
    print(f"{len(TURNS_DEG)} turns of the lattice frame: {', '.join(str(t) for t in TURNS_DEG)} (degrees)")
    print(f"{'mesh':16} {'measure':7} {'min':>8} {'median':>8} {'max':>8}  holds   (as chosen)")
    for names, limits in ((STAR, STAR_LIMITS), (HARD, HARD_LIMITS)):
        for rel in names:
            stem = Path(rel).stem
            if wanted and stem not in wanted:
                continue
            mesh = load_mesh(ASSETS / rel)
            rows = []
            for turn in TURNS_DEG:
                res = fit(mesh, FitSettings(refine=True, rotation=turn, rings=rings))
                rep = fit_report(mesh, res.lattice, res.stats)
                rows.append([read(rep["distance"], rep["quality"]) for _, read, _, _ in MEASURES])
            values = np.array(rows, dtype=np.float64)
            for j, (name, _, larger, key) in enumerate(MEASURES):
                limit = limits[key] if key else FIXED[name]
                ok = sum(holds(x, larger, limit) for x in values[:, j])
                col = values[:, j]
                fmt = (lambda x: f"{x:8.0f}") if name == "flip" else (lambda x: f"{x:8.3f}")
                print(f"{stem[:16]:16} {name:7} {fmt(col.min())} {fmt(np.median(col))} {fmt(col.max())}  "
                      f"{ok}/{len(col)}     {fmt(col[0]).strip()}")


if __name__ == "__main__":
    main()
