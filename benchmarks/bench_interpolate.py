"""Interpolation benchmark (issue: morph sequences). Male_Casual split into its six material parts
(Hair, Socks, Eyes, Pants, Skin, Shirt), each with a 64x128 lattice, morphing into the triceratops
(three parts; the other three shrink into points) with principal part frames, a parent and part
scenarios: the time to interpolate one frame (all parts: frames by slerp, shapes, colours, normals),
as frames per second, then with the blended in-between normals (``[timeline] normals = "blend"``, one
vertex-normal pass per part in mid-morph), and the time to write one frame's mesh (PLY with colours and
normals).
Target: >= 1000 interpolated frames per second on 2 cores (the paper's whole system ran at 11).

    MORPH_ASSETS=../shared/meshes .venv/bin/python benchmarks/bench_interpolate.py
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from assets import ASSETS  # benchmarks/assets.py
SCENE = f"""
[fit]
rows = 64
cols = 128
[timeline]
frames_per_segment = 200
[parts]
pairing = "auto"
[[part]]
name = "Skin"
frame = "principal"
[[part]]
name = "Eyes"
parent = "Skin"
start = 0.4
[[part]]
name = "Hair"
end = 0.6
[[keyframe]]
mesh = "{ASSETS}/quaternius/Male_Casual/Male_Casual.obj"
parts = "materials"
[[keyframe]]
mesh = "{ASSETS}/quaternius/Triceratops/Triceratops.obj"
parts = "materials"
"""


def main() -> None:
    from morph.animate import fit_scene, frame_state
    from morph.export import export_mesh
    from morph.part_morph import TrackPlayer
    from morph.scene_file import load_scene

    with tempfile.TemporaryDirectory() as tmp:
        scene = Path(tmp) / "male_triceratops.toml"
        scene.write_text(SCENE)
        fs = fit_scene(load_scene(scene))
        n = len(fs.keys[0].local)
        print(f"{len(fs.tracks)} parts x {64 * 128 + 2} lattice points = {n} points, {len(fs.faces)} triangles")
        us = np.linspace(0.0, 1.0, 400)
        for untangle in (False, True):
            player = TrackPlayer(fs.tracks, untangle=untangle)
            t0 = time.perf_counter()
            player.state(0, 0.5)            # solves the segment's in-between corrections (once)
            if untangle:
                stats = [p.stats for p in player.paths.values() if p is not None]
                solved = [s for s in stats if "skipped" not in s]
                print(f"in-between corrections (timeline.untangle, once per segment): {time.perf_counter() - t0:.2f} s; "
                      f"{len(solved)} of {len(fs.tracks)} parts have one, moving {sum(s['rows'] for s in solved)} "
                      f"points; {len(stats) - len(solved)} skipped (the plain blend flips over 5% of their triangles)")
            for _ in range(20):
                player.state(0, 0.5)
            runs = []
            for _ in range(5):
                t0 = time.perf_counter()
                for u in us:
                    player.state(0, float(u))
                runs.append((time.perf_counter() - t0) / len(us))
            best, med = min(runs), float(np.median(runs))
            print(f"interpolation (untangle = {str(untangle).lower()}): {1e3 * med:.3f} ms per frame (median of "
                  f"5 x 400 frames, best {1e3 * best:.3f} ms): {1 / med:.0f} frames per second")
        runs = []
        for _ in range(5):
            t0 = time.perf_counter()
            for u in us[::4]:
                player.state(0, float(u))
                player.blend_geometric_normals()
            runs.append((time.perf_counter() - t0) / len(us[::4]))
        med = float(np.median(runs))
        print(f"interpolation with the blended normals (timeline.normals = 'blend', the lattice's own vertex "
              f"normals per part): {1e3 * med:.3f} ms per frame: {1 / med:.0f} frames per second")
        pos, col, nor, _ = frame_state(fs, 100)
        times = []
        for i in range(5):
            t0 = time.perf_counter()
            export_mesh(Path(tmp) / f"frame{i}.ply", pos, fs.faces, nor, col)
            times.append(time.perf_counter() - t0)
        print(f"writing one frame's mesh (PLY, colours, normals): {1e3 * float(np.median(times)):.1f} ms")


if __name__ == "__main__":
    main()
