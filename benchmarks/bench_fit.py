"""Fit benchmark (issue: ellipsoid lattice fit). Prints, for LeePerrySmith at 64x128 and 256x512:
BVH build, ray cast, attribute and total milliseconds of the paper's stage (warm, in one process,
median of 15), rays per second, the refinement's time, and the whole `morph fit` command's wall time
from a cold process.

    MORPH_ASSETS=../shared/meshes .venv/bin/python benchmarks/bench_fit.py
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time

from assets import ASSETS  # benchmarks/assets.py


def main() -> None:
    from morph.fit import fit, make_caster
    from morph.mesh_io import load_mesh
    from morph.settings import FitSettings

    mesh = load_mesh(ASSETS / "threejs_leeperrysmith/LeePerrySmith.glb", texture=ASSETS / "threejs_leeperrysmith/Map-COL.jpg")
    print(f"LeePerrySmith: {len(mesh.faces)} triangles; {os.cpu_count()} CPUs")
    print(f"{'lattice':>9} {'build':>8} {'rays':>8} {'attrib':>8} {'total':>8} {'rays/s':>10} {'refine':>8}   (ms, warm, median of 15)")
    for rows, cols in ((64, 128), (256, 512)):
        s = FitSettings(rows=rows, cols=cols, refine=False)
        fit(mesh, s)  # warm-up: kernel compilation
        runs = []
        for _ in range(15):
            t0 = time.perf_counter()
            caster = make_caster(mesh)
            res = fit(mesh, s, caster=caster)
            total = (time.perf_counter() - t0) * 1e3
            runs.append((res.stats.timings_ms["build"], res.stats.timings_ms["rays"],
                         res.stats.timings_ms["attributes"], total, res.stats.rays))
        med = [statistics.median(r[i] for r in runs) for i in range(4)]
        rays = runs[0][4]
        t_ref = []
        for _ in range(3):
            t0 = time.perf_counter()
            fit(mesh, FitSettings(rows=rows, cols=cols))
            t_ref.append((time.perf_counter() - t0) * 1e3 - med[3])
        print(f"{rows}x{cols:<5} {med[0]:8.1f} {med[1]:8.1f} {med[2]:8.1f} {med[3]:8.1f} {rays / (med[1] / 1e3):10.3g} "
              f"{statistics.median(t_ref):8.0f}")
    with tempfile.TemporaryDirectory() as tmp:
        for rows, cols in ((64, 128), (256, 512)):
            t0 = time.perf_counter()
            r = subprocess.run([sys.executable, "-m", "morph.cli", "fit", str(ASSETS / "threejs_leeperrysmith/LeePerrySmith.glb"),
                                "--rows", str(rows), "--cols", str(cols), "-o", f"{tmp}/lee.npz", "-q"], capture_output=True, text=True)
            wall = time.perf_counter() - t0
            print(f"cold `morph fit` {rows}x{cols} (fit + refinement, lattice file): {wall:.2f} s, exit {r.returncode}")


if __name__ == "__main__":
    main()
