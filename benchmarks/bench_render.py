"""Render benchmark (issue: physically based frames). On the duck -> triceratops scene:

1. at 1280x720, 64 spp: per frame, milliseconds in the parameter update, in the render kernel and in
   writing the EXR (all passes), and the share of everything but the render kernel;
2. resident memory after frame 20 and after frame 200 of a long sequence (small images), to show the
   one-scene design keeps it flat; and compiled kernels after the first frame.

    MORPH_ASSETS=../shared/meshes .venv/bin/python benchmarks/bench_render.py
"""

from __future__ import annotations

import resource
import tempfile
import time
from pathlib import Path

from assets import DUCK_TRICERATOPS  # benchmarks/assets.py


def rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * resource.getpagesize() / 2 ** 20


def main() -> None:
    from morph import backend
    from morph.animate import fit_scene, frame_state
    from morph.scene_file import load_scene
    from morph.render_settings import CameraSpec, camera_at
    from render.mitsuba_scene import MorphRenderer, ShownState
    from render.passes import camera_depth, split_channels, write_frame_exr
    from render.scene_dict import look_at_camera
    from render.sequence import original_in_render_frame

    mi, dr = backend.load()
    with tempfile.TemporaryDirectory() as tmp:
        scene_file = Path(tmp) / "duck_triceratops.toml"
        scene_file.write_text(
            '[fit]\nrows = 64\ncols = 128\n[timeline]\nframes_per_segment = 200\n'
            + DUCK_TRICERATOPS)
        fs = fit_scene(load_scene(scene_file))
        originals = [original_in_render_frame(m, k) for m, k in zip(fs.meshes, fs.keys)]
        ground = min(float(k.local[:, 1].min()) for k in fs.keys)
        eye, target = (0.0, 0.25, 1.5), (0.0, -0.02, 0.0)

        orbit = CameraSpec(eye=eye, target=target, fov=38.0, orbit=30.0)      # the camera moves every frame
        cam = look_at_camera(eye, target, fov=38, width=1280, height=720, spp=64)
        r = MorphRenderer(fs.faces, len(fs.keys[0].local), cam, ground, originals)
        print("1280x720, 64 spp, duck -> triceratops (in-between frames), ms per frame:")
        print(f"{'frame':>5} {'update':>8} {'render':>9} {'ids+Z':>7} {'exr':>7} {'other %':>8}")
        print("(update: lattice and camera; render: the kernel in 16-spp passes and their accumulation)")
        for f in range(2, 8):
            pos, col, nor, ft = frame_state(fs, f * 25)
            state = ShownState(pos, nor, col, None, camera_at(orbit, f, 8))
            t0 = time.perf_counter()
            r.show(state)                      # positions, normals, colours, camera: one update()
            dr.eval()
            dr.sync_thread()
            t1 = time.perf_counter()
            img = r.render_frame([state], f, 64)   # 4 sample passes of 16 spp, averaged
            t2 = time.perf_counter()
            passes = split_channels(img)
            passes["id"] = r.pixel_ids()
            passes["Z"] = camera_depth(passes["position"], passes["id"], r.eye, r.target)
            t3 = time.perf_counter()
            write_frame_exr(Path(tmp) / f"bench.{f:04d}.exr", passes, {"morph:frame": f})
            t4 = time.perf_counter()
            ms = [(t1 - t0) * 1e3, (t2 - t1) * 1e3, (t3 - t2) * 1e3, (t4 - t3) * 1e3]
            print(f"{f:5d} {ms[0]:8.1f} {ms[1]:9.1f} {ms[2]:7.1f} {ms[3]:7.1f} {100 * (sum(ms) - ms[1]) / sum(ms):8.2f}")

        cam = look_at_camera(eye, target, fov=38, width=160, height=90, spp=1)
        small = MorphRenderer(fs.faces, len(fs.keys[0].local), cam, ground, originals)
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        compiled_after_first, marks = 0, {}
        for f in range(1, 201):
            pos, col, nor, ft = frame_state(fs, f)
            state = ShownState(pos, nor, col, ft.keyframe, camera_at(orbit, f, 200))
            small.render_passes([state], f, 1)
            hist = dr.kernel_history()
            if f > 1:
                compiled_after_first += sum(1 for k in hist if "cache_hit" in k and not k["cache_hit"] and not k.get("cache_disk"))
            if f in (20, 200):
                marks[f] = rss_mb()
        dr.set_flag(dr.JitFlag.KernelHistory, False)
        print(f"long sequence (160x90): resident memory {marks[20]:.1f} MB after frame 20, {marks[200]:.1f} MB after "
              f"frame 200 ({100 * (marks[200] / marks[20] - 1):+.2f}%); kernels compiled after frame 1: {compiled_after_first}")


if __name__ == "__main__":
    main()
