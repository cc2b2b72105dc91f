"""A morph sequence from a scene file, end to end: fit every keyframe, interpolate, render, preview.

This is the README's main job (``morph demo scenes/paper_demo.toml``). Scene file::

    [sequence]
    frames_per_segment = 12        # in-between frames from one keyframe to the next
    width = 320
    height = 240
    spp = 16
    rows = 64                      # lattice resolution shared by all keyframes
    cols = 128

    [[keyframe]]
    mesh = "$MORPH_ASSETS/khronos_duck/Duck.glb"   # environment variables are expanded
    yaw = -90.0                    # degrees about +Y, so that every model faces +Z
    texture = "..."                # optional: bind a texture the file does not reference

Outputs in the output folder: ``frames/morph.####.exr`` (linear Rec.709 RGBA, half float, ZIP),
``frames/morph.####.png`` (sRGB previews), ``contact_sheet.png`` and ``keyframes/*.json`` fit reports.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from morph import config
from morph.color import linear_to_srgb8
from morph.errors import MorphInputError


@dataclass(frozen=True)
class KeyframeSpec:
    mesh: str = field(metadata={"doc": "mesh file; environment variables such as $MORPH_ASSETS are expanded"})
    texture: str | None = field(default=None, metadata={"doc": "base-colour texture to bind"})
    yaw: float = field(default=0.0, metadata={"doc": "rotation about +Y in degrees applied before fitting",
                                              "range": (-360.0, 360.0)})


@dataclass(frozen=True)
class SequenceSpec:
    frames_per_segment: int = field(default=12, metadata={"doc": "frames from one keyframe to the next", "range": (1, 10000)})
    width: int = field(default=320, metadata={"doc": "image width", "range": (1, 16384)})
    height: int = field(default=240, metadata={"doc": "image height", "range": (1, 16384)})
    spp: int = field(default=16, metadata={"doc": "samples per pixel", "range": (1, 1 << 16)})
    rows: int = field(default=64, metadata={"doc": "lattice rings", "range": (2, 4096)})
    cols: int = field(default=128, metadata={"doc": "lattice columns", "range": (3, 8192)})


@dataclass(frozen=True)
class DemoScene:
    sequence: SequenceSpec = field(default_factory=SequenceSpec, metadata={"doc": "timing and image"})
    keyframe: list[KeyframeSpec] = field(default_factory=tuple, metadata={"doc": "two or more models in order"})

    def validate(self, where: str) -> None:
        if len(self.keyframe) < 2:
            raise MorphInputError(f"{where}.keyframe: a morph needs two or more keyframes, got {len(self.keyframe)}")


def _expand(path: str, where: str) -> Path:
    if "$" in path:
        for name in ("MORPH_ASSETS",):
            if f"${name}" in path or f"${{{name}}}" in path:
                if name not in os.environ:
                    raise MorphInputError(f"{where}: uses ${name}, which is not set (point it at the shared meshes)")
        path = os.path.expandvars(path)
    return Path(path)


def load_scene(path: str | Path) -> DemoScene:
    data = config.load_toml(path)
    return config.parse(data, DemoScene, f"{path}")


def _yawed(mesh, yaw_deg: float):
    from morph.lattice import rotation_from_euler_deg
    from morph.mesh_io import SourceMesh

    if yaw_deg == 0.0:
        return mesh
    r = rotation_from_euler_deg([0.0, yaw_deg, 0.0])
    return SourceMesh(**{**mesh.__dict__, "vertices": mesh.vertices @ r.T, "normals": mesh.normals @ r.T})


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


def run_demo(scene_path: str | Path, out_dir: str | Path) -> dict:
    """Fit, interpolate and render the scene; returns a summary with the output paths."""
    from PIL import Image

    from morph.atomic import atomic_write, check_writable
    from morph.fit import fit
    from morph.interpolate import blend, keyframe, smoothstep
    from morph.mesh_io import load_mesh
    from morph.report import fit_report
    from morph.settings import FitSettings

    from .mitsuba_scene import MorphRenderer
    from .scene_dict import look_at_camera

    scene = load_scene(scene_path)
    seq = scene.sequence
    out = Path(out_dir)
    check_writable(out / "frames" / "x.exr", "frames")
    check_writable(out / "keyframes" / "x.json", "reports")
    meshes = []
    for i, k in enumerate(scene.keyframe):
        where = f"{scene_path}: keyframe[{i}]"
        mesh_path = _expand(k.mesh, f"{where}.mesh")
        tex = None if k.texture is None else _expand(k.texture, f"{where}.texture")
        meshes.append((mesh_path, _yawed(load_mesh(mesh_path, texture=tex), k.yaw)))
    t0 = time.perf_counter()
    keys = []
    for i, (path, mesh) in enumerate(meshes):
        t = time.perf_counter()
        res = fit(mesh, FitSettings(rows=seq.rows, cols=seq.cols))
        rep = fit_report(mesh, res.lattice, res.stats)
        atomic_write(out / "keyframes" / f"{i:02d}_{path.stem}.json", lambda tmp: Path(tmp).write_text(json.dumps(rep, indent=2)))
        _progress(f"[fit {i + 1}/{len(meshes)}] {path.name}: chamfer {rep['distance']['chamfer_pct']:.3f}% "
                  f"of the diagonal, {time.perf_counter() - t:.1f} s")
        keys.append(keyframe(res.lattice))
    faces = res.lattice.faces
    ground = min(float(k.local[:, 1].min()) for k in keys)
    camera = look_at_camera((0.0, 0.25, 1.5), (0.0, -0.02, 0.0), fov=38, width=seq.width, height=seq.height, spp=seq.spp)
    renderer = MorphRenderer(faces, len(keys[0].local), camera, ground)
    n_frames = seq.frames_per_segment * (len(keys) - 1) + 1
    previews, frame_times = [], []
    for f in range(n_frames):
        seg = min(f // seq.frames_per_segment, len(keys) - 2)
        t = (f - seg * seq.frames_per_segment) / seq.frames_per_segment
        pos, col, nor = blend(keys[seg], keys[seg + 1], smoothstep(t), place=False)
        tf = time.perf_counter()
        rgba = renderer.render(pos, nor, col, seed=f)
        frame_times.append(time.perf_counter() - tf)
        number = f + 1
        write_exr(out / "frames" / f"morph.{number:04d}.exr", rgba,
                  {"morph:frame": number, "morph:time": float(seg + t), "morph:scene": str(scene_path)})
        srgb = linear_to_srgb8(rgba[..., :3])
        atomic_write(out / "frames" / f"morph.{number:04d}.png", lambda tmp: Image.fromarray(srgb).save(tmp, format="PNG"))
        previews.append(srgb)
        _progress(f"[render] frame {number}/{n_frames} ({100 * number // n_frames}%) {frame_times[-1]:.2f} s")
    sheet = out / "contact_sheet.png"
    atomic_write(sheet, lambda tmp: Image.fromarray(contact_sheet(previews)).save(tmp, format="PNG"))
    return {"frames": n_frames, "frames_dir": str(out / "frames"), "contact_sheet": str(sheet),
            "seconds": time.perf_counter() - t0, "mean_frame_s": float(np.mean(frame_times))}
