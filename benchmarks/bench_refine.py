"""Refinement benchmark (issue: faithful approximations of hard shapes). Prints, at 64x128, for the two
tiers of meshes, star-like ones of the same kind outside the issue's list, and the shapes a genus-0
lattice cannot cover: Chamfer, Hausdorff, F-score at 0.5%, mean normal deviation, uncovered area,
flipped and degenerate faces, share of triangles with a minimum angle >= 2 degrees, the refinement's
time and method (``sph``: spherical map, ``emb``: from the progressive embedding, ``env``: envelope,
with the reason; :func:`method_label`); the paper's stage alone and refined, and whether each tier's
thresholds hold (time: at most 1 s for meshes up to 20k triangles).

    MORPH_ASSETS=../shared/meshes .venv/bin/python benchmarks/bench_refine.py [--repeat N] [--rings surface]

The time is that of the refinement alone, after one untimed refinement (the first one in a process also
pays for imports and caches: 0-400 ms more on Duck here); ``--repeat N`` refines each mesh N times and
prints the median time (run-to-run spread on this 2-core machine: about 10% within minutes, but its
speed drifts: Duck's median 806 ms in one run and 1154 ms in another an hour later, the same lattice).
A fixed reference workload (:func:`reference_ms`) is timed before and after the table, so that tables
from different runs can be read against each other.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from assets import ASSETS  # benchmarks/assets.py
STAR = ["khronos_duck/Duck.glb", "threejs_leeperrysmith/LeePerrySmith.glb", "keenan_crane/spot/spot_triangulated.obj",
        "keenan_crane/blub/blub_triangulated.obj", "odedstein_meshes/penguin/penguin.obj", "khronos_suzanne/glTF/Suzanne.gltf"]
HARD = ["quaternius/Vase/Vase.obj", "quaternius/Triceratops/Triceratops.obj", "quaternius/Male_Casual/Male_Casual.obj"]
# the same kinds, not in the list: a subdivision control mesh, a faceted bottle, a box
MORE_STAR = ["odedstein_meshes/penguin/penguin_control_mesh.obj", "trimesh_models/fuze.obj",
             "khronos_boxvertexcolors/BoxVertexColors.gltf"]
OTHER = ["keenan_crane/bob/bob_tri.obj", "trimesh_models/octagonal_pocket.ply", "odedstein_meshes/cube/cube_no_bottom.obj",
         "quaternius/Bucket/Bucket.obj"]


# the thresholds: Chamfer and Hausdorff in % of the diagonal, F-score at 0.5%, mean normal deviation
STAR_LIMITS = {"chamfer": 0.1, "hausdorff": 2.0, "fscore": 0.97, "normals": 8.0}
HARD_LIMITS = {"chamfer": 0.3, "hausdorff": 5.0, "fscore": 0.90, "normals": 12.0}


def reference_ms(repeat: int = 5) -> float:
    """The fastest of ``repeat`` runs of a fixed workload of the refinement's kind, in ms: the exact
    closest points of 20k points near a 64x128 lat-long sphere (16k triangles) on its closest-point index,
    and the index built, on one thread (``morph.closest.PARALLEL_QUERIES`` raised past its size, so that
    how many threads the refinement's queries use does not change it). It reads the host's speed, not
    the refinement's."""
    import time

    import morph.closest as closest
    from morph.lattice import lattice_faces, unit_points

    v, f = unit_points(64, 128), lattice_faces(64, 128)
    pts = np.random.default_rng(0).normal(size=(20000, 3))
    pts *= (1 + 0.01 * np.random.default_rng(1).normal(size=(20000, 1))) / np.linalg.norm(pts, axis=1, keepdims=True)
    best = np.inf
    parallel, closest.PARALLEL_QUERIES = closest.PARALLEL_QUERIES, len(pts) + 1
    try:
        for _ in range(repeat):
            t0 = time.perf_counter()
            closest.ClosestPointIndex(v, f).query(pts)
            best = min(best, time.perf_counter() - t0)
    finally:
        closest.PARALLEL_QUERIES = parallel
    return best * 1e3


def passes(d: dict, q: dict, limits: dict) -> dict:
    """Which of the issue's thresholds a report meets."""
    return {"chamfer": d["chamfer_pct"] <= limits["chamfer"], "hausdorff": d["hausdorff_pct"] <= limits["hausdorff"],
            "F": d["fscore_0.5pct"]["f"] >= limits["fscore"], "normals": d["normal_deviation_deg"]["mean"] <= limits["normals"],
            "flipped": q["flipped"] == 0, "degenerate": q["degenerate"] == 0,
            "angles": q["share_min_angle_ge_2deg"] >= 0.99}


def method_label(r: dict) -> str:
    """``sph`` (spherical map from the conformal map), ``emb`` (from the progressive embedding), ``+relax``
    where the lattice relaxation was kept, ``(conformal: N flipped, D% off)`` where the embedding's
    lattice was kept over the conformal map's (N flipped triangles, its farthest sample D% of the
    diagonal away: ``morph.refine.FAR_SAMPLE``); or ``env (why)``."""
    if "why_not_spherical" in r:
        return f"env ({r['why_not_spherical']})"
    label = "emb" if r.get("map") == "progressive embedding" else "sph"
    label += "+relax" if (r.get("relax") or {}).get("kept") else ""
    if "conformal_tried" in r:
        tried = r["conformal_tried"]
        label += f" (conformal: {tried['flipped']} flipped, {100 * tried['farthest_sample']:.1f}% off)"
    return label


#: the issue's time limit: refinement at 64x128 in at most this many ms for meshes up to MAX_TRIANGLES
TIME_LIMIT_MS = 1000.0
MAX_TRIANGLES = 20000


def verdict(d: dict, q: dict, limits: dict, r: dict, triangles: int) -> str:
    """The thresholds a refined fit misses (``r``: its refinement stats; the time limit applies to
    meshes of at most ``MAX_TRIANGLES`` triangles)."""
    failed = [k for k, ok in passes(d, q, limits).items() if not ok]
    if triangles <= MAX_TRIANGLES and r.get("time_ms", 0) > TIME_LIMIT_MS:
        failed.append("time")
    return "all met" if not failed else "missed: " + ", ".join(failed)


def figures(d: dict, q: dict, r: dict) -> str:
    """The table's measured columns (header in :func:`main`), from a fit report and refinement stats."""
    return (f"{d['chamfer_pct']:7.3f} {d['hausdorff_pct']:6.2f} {d['fscore_0.5pct']['f']:6.3f} "
            f"{d['normal_deviation_deg']['mean']:5.1f} {d['uncovered_area_share']:6.3f} {q['flipped']:5d} "
            f"{q['degenerate']:5d} {q['share_min_angle_ge_2deg']:6.3f} {r.get('time_ms', 0):6.0f}")


def main() -> None:
    import argparse

    from morph.fit import fit
    from morph.fit_file import topology_warnings
    from morph.mesh_io import load_mesh
    from morph.report import fit_report
    from morph.settings import FitSettings

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeat", type=int, default=1, help="refinements per mesh; the median time is printed")
    parser.add_argument("--rings", choices=("slices", "surface"), default="slices",
                        help="the refined rings ([fit] rings): the paper's slices (default) or even on the surface")
    args = parser.parse_args()
    repeat, rings = args.repeat, args.rings
    fit(load_mesh(ASSETS / STAR[0]), FitSettings(refine=True))      # warm-up, untimed
    print(f"[fit] rings = {rings!r}")
    print(f"host reference workload (reference_ms): {reference_ms():.0f} ms before the table")
    print(f"{'mesh':24} {'stage':7} {'chamf%':>7} {'haus%':>6} {'F@.5%':>6} {'nrm':>5} {'uncov':>6} {'flip':>5} "
          f"{'degen':>5} {'ang>=2':>6} {'ms':>6} method / thresholds")
    for tier, names, limits in (("star-like", STAR, STAR_LIMITS), ("concave/limbs", HARD, HARD_LIMITS),
                                ("star-like, not in the issue's list", MORE_STAR, STAR_LIMITS),
                                ("not genus-0 / open / bodies", OTHER, None)):
        print(f"-- {tier}")
        for rel in names:
            mesh = load_mesh(ASSETS / rel)
            for refine in (False, True):
                res = fit(mesh, FitSettings(refine=refine, rings=rings))
                rep = fit_report(mesh, res.lattice, res.stats)
                d, q, r = rep["distance"], rep["quality"], res.stats.refine
                if refine and repeat > 1:
                    times = [r["time_ms"]] + [fit(mesh, FitSettings(refine=True, rings=rings)).stats.refine["time_ms"]
                                              for _ in range(repeat - 1)]
                    r = {**r, "time_ms": float(np.median(times))}
                how = ""
                if refine:
                    how = method_label(r) + ("" if limits is None else "  " + verdict(d, q, limits, r, len(mesh.faces)))
                print(f"{Path(rel).stem[:24]:24} {'refined' if refine else 'paper':7} {figures(d, q, r)} {how}")
            for w in topology_warnings(mesh):
                print(f"   warning: {w}")
    print(f"host reference workload (reference_ms): {reference_ms():.0f} ms after the table")


if __name__ == "__main__":
    main()
