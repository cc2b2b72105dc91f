"""A morph sequence from a scene file, end to end: fit every keyframe, interpolate, render, preview.

This is the README's main job (``morph demo scenes/paper_demo.toml``); the scene format is documented
in :mod:`morph.scene_file`. Outputs in the output folder: ``frames/morph.####.exr`` (linear Rec.709
RGBA, half float, ZIP, with ``chromaticities``), ``frames/morph.####.png`` (sRGB previews),
``contact_sheet.png``, ``morph.glb`` (morph targets + animation), ``keyframes/*.json`` fit reports and
``swap_jumps.json``: at each keyframe, how much the rendered original differs from the rendered
approximation it replaces (the jump of the swap, paper section 2) and the largest geometric distance.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from morph.color import linear_to_srgb8


def _progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def write_exr(path: Path, rgba: np.ndarray, header_extra: dict) -> None:
    import OpenEXR

    from morph.atomic import atomic_write

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
              # Rec.709 primaries, D65 white: linear scene-referred values
              "chromaticities": (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)}
    header.update(header_extra)
    channels = {"RGBA": np.ascontiguousarray(rgba.astype(np.float16))}
    atomic_write(path, lambda tmp: OpenEXR.File(header, channels).write(str(tmp)))


def contact_sheet(images: list[np.ndarray], columns: int = 6) -> np.ndarray:
    """sRGB thumbnails ``(h, w, 3)`` uint8 tiled in a grid with a 4-pixel gutter."""
    h, w = images[0].shape[:2]
    rows = -(-len(images) // columns)
    sheet = np.full((rows * (h + 4) + 4, columns * (w + 4) + 4, 3), 24, dtype=np.uint8)
    for i, im in enumerate(images):
        r, c = divmod(i, columns)
        sheet[4 + r * (h + 4): 4 + r * (h + 4) + h, 4 + c * (w + 4): 4 + c * (w + 4) + w] = im
    return sheet


def original_in_render_frame(mesh, key):
    """A keyframe's source model placed in the keyframe's normalised frame, with its appearance."""
    from .mitsuba_scene import OriginalMesh

    v = (mesh.vertices - key.translation) / key.scale
    textured = [m.texture for m in mesh.materials if m.texture is not None]
    if mesh.uv is not None and textured:
        return OriginalMesh(v, mesh.faces, mesh.normals, uv=mesh.uv, texture=textured[0].image)
    if mesh.vertex_colors is not None:
        return OriginalMesh(v, mesh.faces, mesh.normals, colors=mesh.vertex_colors)
    # face or material colours: give every face its own three corners
    colors = mesh.face_colors if mesh.face_colors is not None else \
        np.array([m.color for m in mesh.materials])[mesh.face_material]
    corners = mesh.faces.reshape(-1)
    return OriginalMesh(v[corners], np.arange(len(corners)).reshape(-1, 3), mesh.normals[corners],
                        colors=np.repeat(colors, 3, axis=0))


def run_demo(scene_path: str | Path, out_dir: str | Path, frames_spec: str | None = None) -> dict:
    """Fit, interpolate and render the scene; returns a summary with the output paths."""
    from PIL import Image

    from morph.animate import fit_scene, frame_state, write_gltf
    from morph.atomic import atomic_write, check_writable
    from morph.scene_file import load_scene, parse_frames

    from .mitsuba_scene import MorphRenderer
    from .scene_dict import look_at_camera

    scene = load_scene(scene_path)
    frames = parse_frames(frames_spec, scene.timeline)
    out = Path(out_dir)
    check_writable(out / "frames" / "x.exr", "frames")
    check_writable(out / "keyframes" / "x.json", "reports")
    t0 = time.perf_counter()
    fs = fit_scene(scene, out / "keyframes")
    write_gltf(out / "morph.glb", fs)
    ground = min(float(k.local[:, 1].min()) for k in fs.keys)
    r = scene.render
    camera = look_at_camera((0.0, 0.25, 1.5), (0.0, -0.02, 0.0), fov=38, width=r.width, height=r.height, spp=r.spp)
    originals = [original_in_render_frame(m, k) for m, k in zip(fs.meshes, fs.keys)]
    renderer = MorphRenderer(fs.faces, len(fs.keys[0].local), camera, ground, originals)
    previews, frame_times = [], []
    jumps: dict = {}
    for n, f in enumerate(frames, 1):
        pos, col, nor, ft = frame_state(fs, f)
        tf = time.perf_counter()
        # keyframes and holds show the original model (paper section 2)
        rgba = renderer.render(pos, nor, col, seed=f, original=ft.keyframe)
        if ft.keyframe is not None and ft.keyframe not in jumps:
            # the jump the swap causes: the same frame with the approximation instead, same seed
            approx = renderer.render(pos, nor, col, seed=f)
            diff = np.abs(approx[..., :3] - rgba[..., :3]).max(axis=2)
            jumps[ft.keyframe] = {"frame": f, "mean_abs_rgb": float(diff.mean()),
                                  "pixels_over_0.05": float((diff > 0.05).mean()),
                                  "hausdorff_pct": fs.reports[ft.keyframe]["distance"]["hausdorff_pct"]}
        frame_times.append(time.perf_counter() - tf)
        write_exr(out / "frames" / f"morph.{f:04d}.exr", rgba,
                  {"morph:frame": f, "morph:time": float(ft.morph_time), "morph:scene": str(scene_path),
                   "morph:shows": "original" if ft.keyframe is not None else "lattice"})
        srgb = linear_to_srgb8(rgba[..., :3])
        atomic_write(out / "frames" / f"morph.{f:04d}.png", lambda tmp: Image.fromarray(srgb).save(tmp, format="PNG"))
        previews.append(srgb)
        _progress(f"[render] frame {f} ({n}/{len(frames)}, {100 * n // len(frames)}%) {frame_times[-1]:.2f} s")
    atomic_write(out / "swap_jumps.json", lambda tmp: Path(tmp).write_text(json.dumps(
        {str(k): v for k, v in sorted(jumps.items())}, indent=2)))
    for k, j in sorted(jumps.items()):
        _progress(f"[swap] keyframe {k} (frame {j['frame']}): original vs approximation differ by "
                  f"{j['mean_abs_rgb']:.4f} mean |RGB|, {100 * j['pixels_over_0.05']:.1f}% of pixels by > 0.05; "
                  f"largest distance {j['hausdorff_pct']:.2f}% of the diagonal")
    sheet = out / "contact_sheet.png"
    atomic_write(sheet, lambda tmp: Image.fromarray(contact_sheet(previews)).save(tmp, format="PNG"))
    return {"frames": len(frames), "frames_dir": str(out / "frames"), "contact_sheet": str(sheet),
            "gltf": str(out / "morph.glb"), "seconds": time.perf_counter() - t0,
            "mean_frame_s": float(np.mean(frame_times))}
