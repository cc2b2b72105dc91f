"""Morph quality benchmark (issue: morph sequences), on the paper's duck -> triceratops pair at 64x128:

* lattice triangles flipped in the in-between frames: a triangle is flipped when its geometric normal
  points against the mean of the frame's vertex normals (as rendered: ``[timeline] normals = "blend"``,
  and for comparison ``"interpolated"``); counted at the two keyframes and in every
  in-between frame, reporting those flipped in some in-between frame but at neither end (target 0);
  the same over 799 evenly spaced times, not only the frames;
  and, geometry only, the triangles that fold over during the morph (their orientation reversed against
  their orientation at both ends), and those that face against the in-between lattice's own vertex
  normals (crumples) at neither end; with and without the in-between correction
  (``[timeline] untangle``, ``morph/inbetween.py``), and what the correction cost;
* the jump at each swap (the keyframes show the original models): the largest distance between the
  original and its approximation (fit report, % of the diagonal), and the rendered difference at the
  swap (mean |RGB| and share of pixels off by more than 0.05, 256x192, 16 spp, same seed).

    MORPH_ASSETS=../shared/meshes .venv/bin/python benchmarks/bench_morph_quality.py [--picture PNG]

``--picture`` also renders in-between frames 9, 13, 17 and 21 at 480x360, with the in-between
correction (top row) and without it (bottom row), as one PNG.
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from assets import DUCK_TRICERATOPS  # benchmarks/assets.py
SCENE = """
[fit]
rows = 64
cols = 128
[timeline]
frames_per_segment = 24
[render]
width = 256
height = 192
""" + DUCK_TRICERATOPS


def flipped(pos, nor, faces) -> np.ndarray:
    tri = pos[faces]
    g = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return np.einsum("ij,ij->i", g, nor[faces].mean(axis=1)) < 0


def face_normals(pos, faces) -> np.ndarray:
    tri = pos[faces]
    return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])


def crumpled(pos, faces) -> np.ndarray:
    """Triangles facing against their corners' area-weighted normals of the lattice itself."""
    from morph.lattice import vertex_normals

    return np.einsum("ij,ij->i", face_normals(pos, faces), vertex_normals(pos, faces)[faces].sum(axis=1)) < 0


def flip_counts(fs, mode: str) -> None:
    """Prints the flipped and folded triangles of ``fs``'s frames, with its ``[timeline] normals`` mode."""
    from morph.animate import frame_state

    tl = fs.scene.timeline
    ends, end_normals, end_crumpled = [], [], np.zeros(len(fs.faces), bool)
    for f in (tl.start, tl.last):
        pos, _, nor, _ = frame_state(fs, f)
        ends.append(flipped(pos, nor, fs.faces))
        end_normals.append(face_normals(pos, fs.faces))
        end_crumpled |= crumpled(pos, fs.faces)
    at_ends = ends[0] | ends[1]
    during = np.zeros(len(fs.faces), bool)
    folded = np.zeros(len(fs.faces), bool)
    crumples = np.zeros(len(fs.faces), bool)
    worst = 0
    for f in range(tl.start + 1, tl.last):
        pos, _, nor, _ = frame_state(fs, f)
        fl = flipped(pos, nor, fs.faces)
        during |= fl
        crumples |= crumpled(pos, fs.faces)
        worst = max(worst, int(fl.sum()))
        g = face_normals(pos, fs.faces)
        folded |= (np.einsum("ij,ij->i", g, end_normals[0]) < 0) & (np.einsum("ij,ij->i", g, end_normals[1]) < 0)
    print(f"normals = {mode!r}: {len(fs.faces)} lattice triangles; flipped at the duck {int(ends[0].sum())}, at the "
          f"triceratops {int(ends[1].sum())}; in some in-between frame {int(during.sum())} (most in one frame {worst}); "
          f"flipped in between but at neither end: {int((during & ~at_ends).sum())} (target 0)")
    print(f"geometric folds: triangles whose orientation in some in-between frame is reversed against both "
          f"ends' orientations (the lattice folding over during the morph): {int(folded.sum())}; crumples: "
          f"triangles facing against the lattice's own vertex normals in some in-between frame and at neither "
          f"end (by either rule): {int((crumples & ~end_crumpled & ~at_ends).sum())}")


def picture(path: Path, tmp: Path) -> None:
    """The comparison PNG of the module doc."""
    from PIL import Image

    from render.preview import display_frames
    from render.sequence import contact_sheet, frame_path, render_sequence

    frames, images = [9, 13, 17, 21], []
    for untangle in ("true", "false"):
        d = tmp / f"untangle_{untangle}"
        d.mkdir()
        (d / "scene.toml").write_text(SCENE.replace("frames_per_segment = 24", f"frames_per_segment = 24\nuntangle = {untangle}")
                                      .replace("width = 256\nheight = 192", "width = 480\nheight = 360"))
        pattern = str(d / "frame.####.exr")
        render_sequence(d / "scene.toml", pattern, ",".join(map(str, frames)))
        images += display_frames([frame_path(pattern, f) for f in frames])
    Image.fromarray(contact_sheet(images, columns=len(frames))).save(path)
    print(f"frames {frames} with the correction (top) and without (bottom): {path}")


def keyframe_flips(fs) -> np.ndarray:
    """The triangles flipped at the first or the last keyframe."""
    from morph.animate import frame_state

    out = np.zeros(len(fs.faces), bool)
    for f in (fs.scene.timeline.start, fs.scene.timeline.last):
        pos, _, nor, _ = frame_state(fs, f)
        out |= flipped(pos, nor, fs.faces)
    return out


def worse_at_ends(fs) -> int:
    """Triangles flipped at a keyframe that the in-between correction flips in a frame where the plain
    blend does not (it must not)."""
    from morph.animate import frame_state
    from morph.part_morph import TrackPlayer

    plain = TrackPlayer(fs.tracks, untangle=False)
    tl = fs.scene.timeline
    at_ends = keyframe_flips(fs)
    worse = np.zeros(len(fs.faces), bool)
    for f in range(tl.start + 1, tl.last):
        pos, _, nor, ft = frame_state(fs, f)
        p0, _, _ = plain.state(ft.segment, ft.u)
        worse |= at_ends & flipped(pos, nor, fs.faces) & ~flipped(p0, plain.blend_geometric_normals(), fs.faces)
    return int(worse.sum())


def extra_motion(fs) -> None:
    """Prints how much the in-between correction adds to the points' motion from frame to frame (the
    largest difference between a point's step with and without it, % of the diagonal), beside the plain
    blend's own largest step."""
    from morph.animate import frame_state
    from morph.part_morph import TrackPlayer

    plain = TrackPlayer(fs.tracks, untangle=False)
    tl = fs.scene.timeline
    worst, at, own, before = 0.0, None, 0.0, None
    for f in range(tl.start, tl.last + 1):
        pos, _, _, ft = frame_state(fs, f)
        p0 = plain.state(ft.segment, ft.u)[0].copy()
        if before is not None:
            extra = float(np.linalg.norm((pos - before[0]) - (p0 - before[1]), axis=1).max())
            own = max(own, float(np.linalg.norm(p0 - before[1], axis=1).max()))
            if extra > worst:
                worst, at = extra, f
        before = (pos, p0)
    print(f"motion the correction adds from one frame to the next: at most {100 * worst:.2f}% of the diagonal "
          f"(frame {at}); the plain blend's own largest step: {100 * own:.2f}%")


def dense_sweep(fs, count: int = 799) -> None:
    """Prints the triangles flipped at neither end at ``count`` evenly spaced part times (not only the
    frames): with the correction interpolated between its samples, and checked at each time (the default)."""
    from morph.part_morph import TrackPlayer

    faces, ends = fs.faces, keyframe_flips(fs)
    for label, kw in (("interpolated", {"exact": False}), ("checked at each time", {})):
        player = TrackPlayer(fs.tracks, cache_dir=fs.cache_dir, **kw)     # (the correction solved once)
        bad, times = np.zeros(len(faces), bool), 0
        for u in np.linspace(0.0, 1.0, count + 2)[1:-1]:
            pos, _, _ = player.state(0, float(u))
            now = flipped(pos, player.blend_geometric_normals(), faces) & ~ends
            bad |= now
            times += bool(now.any())
        print(f"{count} evenly spaced times, correction {label}: {int(bad.sum())} triangles flipped at neither end, "
              f"at {times} of the times")


def main() -> None:
    import argparse

    from render.sequence import run_demo

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--picture", type=Path, help="also write the comparison PNG here")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        scene = Path(tmp) / "duck_triceratops.toml"
        scene.write_text(SCENE)
        from morph.animate import fit_scene
        from morph.scene_file import load_scene

        fs = fit_scene(load_scene(scene), cache_dir=Path(tmp) / "cache")   # (its players share the correction)
        for mode, untangle in (("blend", True), ("blend", False), ("interpolated", False)):
            print(f"[timeline] untangle = {str(untangle).lower()} (applied with blended normals only):")
            flip_counts(dataclasses.replace(fs, scene=dataclasses.replace(fs.scene, normals=mode, untangle=untangle)),
                        mode)
        print(f"triangles flipped at a keyframe that the correction flips where the plain blend does not: "
              f"{worse_at_ends(fs)} (must be 0)")
        extra_motion(fs)
        dense_sweep(fs)
        for (track, segment), path in sorted(fs.player.paths.items()):
            if path is not None:
                print(f"in-between correction of {fs.tracks[track].name!r}, segment {segment}: {path.stats}")
        from morph.part_morph import TrackPlayer

        us = np.linspace(0.0, 1.0, 200)
        for label, kw in (("plain blend", {"untangle": False}), ("with the correction, interpolated", {"exact": False}),
                          ("with the correction, checked per frame (the default)", {})):
            player = TrackPlayer(fs.tracks, cache_dir=fs.cache_dir, **kw)
            player.state(0, 0.5)        # loads the correction solved above
            t0 = time.perf_counter()
            for u in us:
                player.state(0, float(u))
            print(f"interpolation, {label}: {1e3 * (time.perf_counter() - t0) / len(us):.2f} ms per frame")
        res = run_demo(scene, Path(tmp) / "demo")
        jumps = json.loads((Path(tmp) / "demo" / "swap_jumps.json").read_text())
        for k, j in sorted(jumps.items()):
            print(f"swap at keyframe {k} (frame {j['frame']}): largest distance original-approximation "
                  f"{j['hausdorff_pct']:.2f}% of the diagonal; rendered difference {j['mean_abs_rgb']:.4f} mean |RGB|, "
                  f"{100 * j['pixels_over_0.05']:.1f}% of pixels by > 0.05")
        print(f"({res['frames']} frames rendered in {res['seconds']:.0f} s)")
        if args.picture:
            picture(args.picture, Path(tmp))


if __name__ == "__main__":
    main()
