"""Refinement benchmark (issue: faithful approximations of hard shapes). Prints, at 64x128, for the two
tiers of meshes and the shapes a genus-0 lattice cannot cover: Chamfer, Hausdorff, F-score at 0.5%,
mean normal deviation, uncovered area, flipped and degenerate faces, share of triangles with a minimum
angle >= 2 degrees, and the refinement's time; the paper's stage alone and refined.

    MORPH_ASSETS=../shared/meshes .venv/bin/python benchmarks/bench_refine.py
"""

from __future__ import annotations

from pathlib import Path

from assets import ASSETS  # benchmarks/assets.py
STAR = ["khronos_duck/Duck.glb", "threejs_leeperrysmith/LeePerrySmith.glb", "keenan_crane/spot/spot_triangulated.obj",
        "keenan_crane/blub/blub_triangulated.obj", "odedstein_meshes/penguin/penguin.obj", "khronos_suzanne/glTF/Suzanne.gltf"]
HARD = ["quaternius/Vase/Vase.obj", "quaternius/Triceratops/Triceratops.obj", "quaternius/Male_Casual/Male_Casual.obj"]
OTHER = ["keenan_crane/bob/bob_tri.obj", "trimesh_models/octagonal_pocket.ply", "odedstein_meshes/cube/cube_no_bottom.obj",
         "quaternius/Bucket/Bucket.obj"]


def main() -> None:
    from morph.fit import fit
    from morph.fit_file import topology_warnings
    from morph.mesh_io import load_mesh
    from morph.report import fit_report
    from morph.settings import FitSettings

    print(f"{'mesh':24} {'stage':7} {'chamf%':>7} {'haus%':>6} {'F@.5%':>6} {'nrm':>5} {'uncov':>6} {'flip':>5} "
          f"{'degen':>5} {'ang>=2':>6} {'ms':>6}")
    for tier, names in (("star-like", STAR), ("concave/limbs", HARD), ("not genus-0 / open / bodies", OTHER)):
        print(f"-- {tier}")
        for rel in names:
            mesh = load_mesh(ASSETS / rel)
            for refine in (False, True):
                res = fit(mesh, FitSettings(refine=refine))
                rep = fit_report(mesh, res.lattice, res.stats)
                d, q = rep["distance"], rep["quality"]
                print(f"{Path(rel).stem[:24]:24} {'refined' if refine else 'paper':7} {d['chamfer_pct']:7.3f} "
                      f"{d['hausdorff_pct']:6.2f} {d['fscore_0.5pct']['f']:6.3f} {d['normal_deviation_deg']['mean']:5.1f} "
                      f"{d['uncovered_area_share']:6.3f} {q['flipped']:5d} {q['degenerate']:5d} "
                      f"{q['share_min_angle_ge_2deg']:6.3f} {res.stats.refine.get('time_ms', 0):6.0f}")
            for w in topology_warnings(mesh):
                print(f"   warning: {w}")


if __name__ == "__main__":
    main()
