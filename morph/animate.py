"""``morph animate``: fit every keyframe of a scene, interpolate per frame, write meshes.

Outputs in the output folder:

* ``frames/morph.####.ply``: each requested frame's lattice (positions, normals, 8-bit sRGB colours,
  UVs; see :mod:`morph.export`), written atomically;
* ``morph.glb``: one glTF 2.0 file other tools open: the first keyframe's lattice as the base mesh, one
  morph target per further keyframe (the lattices share topology, which is what morph targets need),
  and an animation of the morph weights that plays the whole timeline at ``fps``. Colours are those of
  the first keyframe (glTF morph targets cannot carry colours portably);
* ``keyframes/NN_name.json``: the fit report of each keyframe.

Shapes are interpolated in each keyframe's normalised frame (:mod:`morph.interpolate`), so models of
very different sizes morph into each other at one scale.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .atomic import atomic_write, check_writable
from .export import export_mesh
from .gltf import GlbBuilder
from .interpolate import Keyframe, blend, keyframe
from .scene_file import Scene


@dataclass(frozen=True, eq=False)
class FittedScene:
    scene: Scene
    keys: tuple            # Keyframe per model
    faces: np.ndarray
    reports: tuple         # fit report per keyframe (None where not measured)
    meshes: tuple = ()     # the source models as fitted (after yaw), for swapping in the originals


def progress(msg: str) -> None:
    """One progress line on stderr (stdout stays for results)."""
    print(msg, file=sys.stderr, flush=True)


def fit_key(path: Path, texture, yaw: float, settings) -> str:
    """What a keyframe's fit depends on: the mesh and texture bytes, the yaw, the fit settings and the
    morph version."""
    import hashlib
    from importlib import metadata

    from .config import to_dict

    h = hashlib.sha256(Path(path).read_bytes())
    if texture is not None:
        h.update(Path(texture).read_bytes())
    try:
        version = metadata.version("morph")
    except metadata.PackageNotFoundError:
        version = "unknown"
    h.update(json.dumps({"yaw": yaw, "fit": to_dict(settings), "morph": version}, sort_keys=True, default=str).encode())
    return h.hexdigest()


def fit_scene(scene: Scene, report_dir: Path | None = None, cache_dir: Path | None = None, stop=None) -> FittedScene:
    """Fit every keyframe. The fit reports (seconds of exact distance queries each) are only measured
    when ``report_dir`` asks for them; a render node that just needs the lattices skips them.

    With ``cache_dir`` (and no reports), each fitted lattice is kept there as a lattice file named by
    :func:`fit_key`, and later runs load it instead of fitting again: the chunks of a farm job fit
    once between them. A fit is deterministic, so a cached lattice is the one a fit would give.
    ``stop()`` is called between keyframes (a farm's SIGTERM lands there)."""
    from .fit import fit
    from .lattice import rotation_from_euler_deg
    from .mesh_io import SourceMesh, load_mesh
    from .report import fit_report

    meshes = []
    for path, tex, yaw in zip(scene.meshes, scene.textures, scene.yaws):   # validate all inputs first
        mesh = load_mesh(path, texture=tex)
        if yaw:
            r = rotation_from_euler_deg([0.0, yaw, 0.0])
            mesh = SourceMesh(**{**mesh.__dict__, "vertices": mesh.vertices @ r.T, "normals": mesh.normals @ r.T})
        meshes.append(mesh)
    from .lattice_file import load_lattice, save_lattice

    keys, reports = [], []
    for i, (path, mesh, settings) in enumerate(zip(scene.meshes, meshes, scene.fits)):
        if stop is not None:
            stop()
        cached = None
        if cache_dir is not None and report_dir is None:
            cached = Path(cache_dir) / f"{fit_key(path, scene.textures[i], scene.yaws[i], settings)}.npz"
            if cached.is_file():
                try:
                    lattice = load_lattice(cached)
                    keys.append(keyframe(lattice))
                    reports.append(None)
                    progress(f"[fit {i + 1}/{len(meshes)}] {path.name}: cached ({cached.name[:12]})")
                    continue
                except Exception:          # a damaged cache entry is fitted again
                    pass
        res = fit(mesh, settings)
        if cached is not None:
            cached.parent.mkdir(parents=True, exist_ok=True)
            save_lattice(cached, res.lattice)
        seconds = res.stats.timings_ms["total"] / 1e3
        if report_dir is None:
            reports.append(None)
            progress(f"[fit {i + 1}/{len(meshes)}] {path.name}: {seconds:.1f} s")
        else:
            rep = fit_report(mesh, res.lattice, res.stats)
            reports.append(rep)
            atomic_write(report_dir / f"{i:02d}_{path.stem}.json", lambda tmp: Path(tmp).write_text(json.dumps(rep, indent=2)))
            progress(f"[fit {i + 1}/{len(meshes)}] {path.name}: chamfer {rep['distance']['chamfer_pct']:.3f}% of the "
                      f"diagonal, {seconds:.1f} s")
        keys.append(keyframe(res.lattice))
    from .lattice import lattice_faces

    return FittedScene(scene, tuple(keys), lattice_faces(scene.fits[0].rows, scene.fits[0].cols), tuple(reports),
                       tuple(meshes))


def frame_state(fs: FittedScene, frame: int):
    """Positions, colours, normals of ``frame`` (normalised frame), and its :class:`FrameTime`."""
    ft = fs.scene.timeline.at(frame)
    a, b = fs.keys[ft.segment], fs.keys[min(ft.segment + 1, len(fs.keys) - 1)]
    pos, col, nor = blend(a, b, ft.u, place=False)
    return pos, col, nor, ft


def write_gltf(path: Path, fs: FittedScene, fps: float = 24.0) -> Path:
    """Base mesh + one morph target per further keyframe + the weights animation over the timeline."""
    base: Keyframe = fs.keys[0]
    targets = [{"POSITION": k.local - base.local, "NORMAL": k.normals - base.normals} for k in fs.keys[1:]]
    tl = fs.scene.timeline
    frames = np.arange(tl.start, tl.last + 1)
    weights = np.zeros((len(frames), len(targets)))
    for i, f in enumerate(frames):
        ft = tl.at(int(f))
        # position = (1-u) K_s + u K_{s+1} = base + (1-u)(K_s - base) + u (K_{s+1} - base)
        if ft.segment >= 1:
            weights[i, ft.segment - 1] = 1.0 - ft.u
        if ft.segment + 1 < len(fs.keys):
            weights[i, ft.segment] = ft.u
    b = GlbBuilder()
    node = b.add_mesh("morph", base.local, fs.faces, base.normals, base.colors, None, targets=targets,
                      weights=weights[0], extras={"targetNames": [f"keyframe_{i}" for i in range(1, len(fs.keys))]})
    b.add_weights_animation(node, (frames - tl.start) / fps, weights)
    return atomic_write(path, b.write)


def animate(scene: Scene, frames: list[int], out_dir: str | Path) -> dict:
    out = Path(out_dir)
    check_writable(out / "frames" / "x.ply", "frames")
    check_writable(out / "keyframes" / "x.json", "reports")
    fs = fit_scene(scene, out / "keyframes")
    for n, f in enumerate(frames, 1):
        pos, col, nor, _ = frame_state(fs, f)
        export_mesh(out / "frames" / f"morph.{f:04d}.ply", pos, fs.faces, nor, col)
        progress(f"[animate] frame {f} ({100 * n // len(frames)}%)")
    glb = write_gltf(out / "morph.glb", fs)
    return {"frames": len(frames), "frames_dir": str(out / "frames"), "gltf": str(glb), "fitted": fs}
