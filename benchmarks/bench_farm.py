"""Farm benchmark (issue: render nodes and farms). A 24-frame preview-quality sequence (duck ->
triceratops, 256x192, 16 spp, denoised) rendered in one run:

1. locally, one ``morph render`` process for all 24 frames;
2. through a one-worker Dask cluster on this machine (``dask scheduler`` and ``dask worker
   --resources render=1`` as separate processes on 127.0.0.1), at several chunk sizes.

Per chunk it reports the overhead, the time a chunk spends on anything but its frames: process start
(Python and morph imports), setup (scene file, fingerprint), the keyframe fits (Mitsuba's import and
ray-casting kernels included), the scene load, the first frame's kernel compile (its time above the
median frame), and Dask's scheduling (client-observed time not spent in the chunk's process). From
the overhead O and the frame time t it gives the chunk size above which O is under 5% of a chunk's
time, n > 19 O / t, and checks it against the measured runs.

    MORPH_ASSETS=../shared/meshes .venv/bin/python benchmarks/bench_farm.py
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from assets import ASSETS, DUCK_TRICERATOPS  # benchmarks/assets.py
BIN = Path(sys.executable).parent
SCENE = """
[fit]
rows = 64
cols = 128
[timeline]
frames_per_segment = 23
[render]
quality = "preview"
width = 256
height = 192
""" + DUCK_TRICERATOPS
CHUNKS = (2, 6, 24)


def run_logs(folder: Path) -> dict:
    return {json.loads(p.read_text())["pid"]: json.loads(p.read_text()) for p in (folder / ".morph" / "logs").glob("run.*.json")}


def breakdown(launched: float, log: dict, t_frame: float) -> dict:
    ph = log["phases"]
    frames = log["frame_seconds"]
    return {"process_start": log["started_epoch"] - launched, "setup": ph["setup_s"], "fit": ph["fit_s"],
            "scene_load": ph["scene_load_s"], "first_frame_compile": max(frames[0] - t_frame, 0.0),
            "frames": float(np.sum(frames))}


def main() -> None:
    env = {**os.environ, "MORPH_ASSETS": str(ASSETS)}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        scene = tmp / "duck_triceratops.toml"
        scene.write_text(SCENE)
        cmd = [sys.executable, "-m", "morph.cli", "render", str(scene), "--frames", "1-24"]

        launched = time.time()
        subprocess.run(cmd + ["-o", str(tmp / "local" / "f.####.exr")], env=env, check=True, capture_output=True)
        wall_local = time.time() - launched
        log = next(iter(run_logs(tmp / "local").values()))
        t_frame = float(np.median(log["frame_seconds"][1:]))
        local = breakdown(launched, log, t_frame)
        overhead_local = wall_local - local["frames"]
        print(f"local, one process, 24 frames: {wall_local:.1f} s wall; frames {local['frames']:.1f} s "
              f"(median {t_frame:.3f} s per frame); overhead {overhead_local:.1f} s:")
        print("  " + ", ".join(f"{k} {v:.2f} s" for k, v in local.items() if k != "frames"))

        sched_file = tmp / "scheduler.json"
        procs = [subprocess.Popen([BIN / "dask", "scheduler", "--host", "127.0.0.1", "--port", "0", "--scheduler-file",
                                   sched_file, "--no-dashboard"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
        try:
            while not sched_file.exists():
                time.sleep(0.1)
            address = json.loads(sched_file.read_text())["address"]
            procs.append(subprocess.Popen([BIN / "dask", "worker", "--scheduler-file", sched_file, "--nthreads", "1",
                                           "--resources", "render=1", "--no-dashboard", "--host", "127.0.0.1"], env=env,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            time.sleep(3.0)
            from render.dask_farm import render_on_dask
            os.environ["MORPH_ASSETS"] = str(ASSETS)
            print(f"\none-worker Dask cluster ({address}), 24 frames. The first chunk of a job fits the keyframes "
                  "(cold); later chunks load the cached lattices (warm). Seconds per warm chunk:")
            print(f"{'chunk':>5} {'chunks':>6} {'wall':>6} {'cold':>6} {'start':>6} {'setup':>6} {'load':>6} {'scene':>6} "
                  f"{'compile':>7} {'sched':>6} {'overhead':>8} {'frames':>7} {'share':>6} {'model':>6}")
            warm_overheads, rows_out = [], []
            for size in CHUNKS:
                out = tmp / f"dask{size}"
                t0 = time.time()
                res = render_on_dask(address, scene, str(out / "f.####.exr"), list(range(1, 25)), size)
                wall = time.time() - t0
                logs = run_logs(out)
                rows = [breakdown(r["launched_epoch"], logs[r["pid"]], t_frame) for r in res["results"]]
                sched = (wall - sum(r["seconds"] for r in res["results"])) / len(rows)
                over = [sum(v for k, v in r.items() if k != "frames") + sched for r in rows]
                cold = over[0]
                if len(rows) > 1:
                    warm = rows[1:]
                    mean = {k: float(np.mean([r[k] for r in warm])) for k in warm[0]}
                    overhead = float(np.mean(over[1:]))
                    warm_overheads.append(overhead)
                    rows_out.append((size, len(rows), wall, cold, mean, sched, overhead))
                else:
                    rows_out.append((size, 1, wall, cold, None, sched, None))
            o = float(np.median(warm_overheads))
            for size, n_chunks, wall, cold, mean, sched, overhead in rows_out:
                model = o / (o + size * t_frame)
                if mean is None:
                    print(f"{size:5d} {n_chunks:6d} {wall:6.1f} {cold:6.2f}   (one chunk: cold only)"
                          f"{'':>43} {'':>6} {100 * model:5.1f}%")
                    continue
                share = overhead / (overhead + mean["frames"])
                print(f"{size:5d} {n_chunks:6d} {wall:6.1f} {cold:6.2f} {mean['process_start']:6.2f} {mean['setup']:6.2f} "
                      f"{mean['fit']:6.2f} {mean['scene_load']:6.2f} {mean['first_frame_compile']:7.2f} {sched:6.2f} "
                      f"{overhead:8.2f} {mean['frames']:7.2f} {100 * share:5.1f}% {100 * model:5.1f}%")
        finally:
            for p in procs:
                p.kill()
                p.wait()
        n = int(np.floor(19 * o / t_frame)) + 1
        print(f"\n(load: the source meshes and the cached lattices; share: measured overhead / chunk time; model: "
              f"O / (O + n t))\nwarm overhead per chunk O = {o:.2f} s, frame t = {t_frame:.3f} s: the overhead is under 5% "
              f"of a chunk's time above {n} frames per chunk (n > 19 O / t); the cold fit, once per job, is "
              f"{local['fit']:.1f} s")


if __name__ == "__main__":
    main()
