"""Why the refinement runs its NumPy work on one thread: what a second thread gets on this machine.

1. Dr.Jit's CPU workers spin for a while after each kernel before they sleep. A ray batch followed by
   ``gap`` ms of single-threaded NumPy work keeps a second core busy for that time: the process's CPU
   time over its wall time, with Dr.Jit's default thread count and with one thread (no workers).
2. A batch of closest-point queries (``morph.closest``) split in two halves on two threads, against one
   thread: idle, and right after a ray batch (the workers spinning).

    .venv/bin/python benchmarks/bench_threads.py

Session 18, 2 cores on a contended host (its steal time rose by 10 s in 40 minutes; the same loop ran
278-405 ms), so the figures move from run to run:

* Dr.Jit's 2 threads: CPU / wall 1.70-2.02 for gaps of 1-20 ms, 1.04-1.20 at 100 ms (one thread:
  0.58-0.98, below 1 where the host took time from the process);
* split exact queries: 0.81-1.19 of one thread's time for 1000 and 3000 queries, 0.48-0.54 for 30000.
  In the refinement, with Dr.Jit's worker spinning, Male_Casual's candidate flip tests (114 batches,
  3140 queries on average) took 716 ms split against 739 ms on one thread: no gain;
* Dr.Jit at one thread during the refinement and every batch of 3000 or more split: the paired per-fit
  time ratio was 0.93-1.03 on seven meshes (6 fits each, alternated in one process), within the noise:
  not kept.

Needs no assets (an icosphere).
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np


def best_ms(fn, repeat: int = 7) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * min(times)


def main() -> None:
    import trimesh

    from morph.backend import load
    from morph.closest import ClosestPointIndex, sample_surface
    from morph.raycast import MitsubaRayCaster

    _, dr = load()
    sphere = trimesh.creation.icosphere(subdivisions=5)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    caster = MitsubaRayCaster(v, f)
    rays = np.random.default_rng(1).normal(size=(8192, 3))
    origins = np.zeros_like(rays)

    def busy(ms: float) -> None:
        end, x = time.perf_counter() + ms / 1e3, np.random.default_rng(0).random(1000)
        while time.perf_counter() < end:
            x = np.sin(x)

    default = dr.thread_count()
    print(f"Dr.Jit threads: {default}")
    for threads in (default, 1):
        dr.set_thread_count(threads)
        for gap in (1, 5, 20, 100):
            wall, cpu = time.perf_counter(), time.process_time()
            for _ in range(20):
                caster.intersect(origins, rays)
                busy(gap)
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
            print(f"  {threads} thread(s), a ray batch then {gap:3d} ms of NumPy: CPU / wall {cpu / wall:.2f}")
    dr.set_thread_count(default)

    index = ClosestPointIndex(v, f)
    pool = ThreadPoolExecutor(1)
    for n in (1000, 3000, 30000):
        pts, _ = sample_surface(v, f, n, seed=2)
        pts = pts + np.random.default_rng(3).normal(size=pts.shape) * 0.002

        def split():
            half = pool.submit(index.query, pts[: n // 2])
            index.query(pts[n // 2:])
            half.result()

        for label, before in (("idle", lambda: None), ("after a ray batch", lambda: caster.intersect(origins, rays))):
            one = best_ms(lambda: (before(), index.query(pts)))
            two = best_ms(lambda: (before(), split()))
            print(f"  {n:6d} exact queries, {label:17}: one thread {one:7.1f} ms, two halves {two:7.1f} ms "
                  f"({two / one:.2f})")


if __name__ == "__main__":
    main()
