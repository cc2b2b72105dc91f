"""``morph render SCENE --scheduler tcp://HOST:PORT``: frame chunks on an existing Dask cluster.

The cluster is the farm's, not ours: ``dask scheduler`` and ``dask worker ... --resources render=1``
started by whoever runs it (``../shared/notes/farm.md``). Each chunk of ``--chunk`` frames is one task
that needs the ``render`` resource (so a worker renders one chunk at a time, whatever its thread
count) and runs ``morph render SCENE --frames CHUNK`` **in a subprocess**: a crash, or a worker killed
mid-chunk, costs a retry, not a dead worker, and since output is resumable (:mod:`render.job`) a retried
chunk skips the frames it had finished. Futures are released as soon as they are handled, so Dask
does not recompute finished chunks whose results were held by a lost worker. The command exits 0 only
when every requested frame is complete for this job (checked from the files at the end).

The worker runs the command with the client's ``MORPH_ASSETS`` and ``MORPH_VARIANT`` when they are set
(paths must mean the same on the workers: a shared filesystem or the same mounts).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from morph.errors import MorphError, MorphInputError

FORWARDED_ENV = ("MORPH_ASSETS", "MORPH_VARIANT", "MORPH_THREADS")


class ChunkFailed(RuntimeError):
    pass


def run_chunk(argv: list[str], env: dict) -> dict:
    """On a worker: one ``morph render`` subprocess for a chunk. Exit 2 (bad input) comes back as a
    result (retrying cannot help); any other failure raises, so Dask retries the chunk."""
    t0 = time.perf_counter()
    launched = time.time()
    p = subprocess.Popen([sys.executable, "-m", "morph.cli", *argv], env={**os.environ, **env},
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, stderr = p.communicate()
    out = {"rc": p.returncode, "seconds": time.perf_counter() - t0, "launched_epoch": launched, "pid": p.pid,
           "stderr": stderr[-2000:], "host": os.uname()[1]}
    if p.returncode not in (0, 2):
        raise ChunkFailed(f"morph render exited {p.returncode}: {stderr.strip().splitlines()[-1:] or ''}")
    return out


def chunks_of(frames: list[int], size: int) -> list[list[int]]:
    return [frames[i:i + size] for i in range(0, len(frames), size)]


def render_on_dask(scheduler: str, scene_path, pattern: str, frames: list[int], chunk: int = 4,
                   overwrite: bool = False, progress: str = "plain", retries: int = 3) -> dict:
    from distributed import Client, as_completed

    from morph.scene_file import load_scene

    from .job import Progress, frame_is_complete, job_fingerprint
    from .sequence import check_pattern, frame_path, normalise_pattern, scene_hash

    pattern = str(Path(check_pattern(normalise_pattern(pattern))).resolve())
    scene = load_scene(scene_path)
    fingerprint = job_fingerprint(scene_hash(scene))
    t0 = time.perf_counter()
    try:
        client = Client(scheduler, timeout="20s")
    except (OSError, TimeoutError) as exc:
        raise MorphInputError(f"--scheduler {scheduler}: cannot reach the Dask scheduler ({exc})") from None
    env = {k: os.environ[k] for k in FORWARDED_ENV if k in os.environ}
    report = Progress(progress, len(frames))
    parts = chunks_of(frames, chunk)
    try:
        futures = {}
        for i, part in enumerate(parts):
            argv = ["render", str(Path(scene_path).resolve()), "--frames", ",".join(map(str, part)), "-o", pattern,
                    "--progress", "plain"] + (["--overwrite"] if overwrite else [])
            fut = client.submit(run_chunk, argv, env, key=f"morph-render-{fingerprint[:12]}-{i}-{time.time_ns()}",
                                resources={"render": 1}, retries=retries, pure=False)
            futures[fut] = part
        report.status(f"{len(parts)} chunks of up to {chunk} frames sent to {scheduler}")
        done_frames, bad, results = 0, [], []
        for fut in as_completed(list(futures)):
            part = futures.pop(fut)
            try:
                res = fut.result()
            except Exception as exc:           # retries exhausted
                bad.append(f"frames {part[0]}-{part[-1]}: {exc}")
                res = None
            finally:
                fut.release()                  # or Dask recomputes it when its worker goes away
            if res is not None:
                results.append({**res, "frames": part})
            if res is not None and res["rc"] == 2:
                raise MorphInputError(res["stderr"].strip().splitlines()[-1].removeprefix("morph: error: "))
            done_frames += len(part)
            report.frame(done_frames, f"chunk {part[0]}-{part[-1]} " +
                         ("failed" if res is None else f"done on {res['host']} in {res['seconds']:.1f} s"))
    finally:
        client.close()
    missing = [f for f in frames if not frame_is_complete(frame_path(pattern, f), fingerprint)]
    if missing or bad:
        raise MorphError(f"{len(missing)} of {len(frames)} frames are missing after the Dask run"
                         + (f" ({'; '.join(bad)})" if bad else ""))
    return {"frames": len(frames), "chunks": len(parts), "pattern": pattern, "results": results,
            "seconds": time.perf_counter() - t0}
