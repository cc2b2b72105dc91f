"""Rendering a morph sequence from a scene file: fit every keyframe, interpolate, render, write frames.

``morph render SCENE --frames SPEC -o out/name.####.exr`` writes the frames (passes and header:
:mod:`render.passes`); ``morph demo`` (the README's main job) also writes sRGB previews, a contact sheet,
an H.264 movie (:mod:`render.preview`), ``morph.glb`` and the keyframes' fit reports. The scene format is :mod:`morph.scene_file`.

Keyframes and holds show the original models (paper section 2), swapped in within the same scene;
``swap_jumps.json`` records, per keyframe, how much the rendered original differs from the rendered
approximation it replaces (the jump of the swap) and the largest geometric distance between them.
"""

from __future__ import annotations

import hashlib
import re
import time
from pathlib import Path

import numpy as np

from morph.animate import progress as _progress
from morph.color import linear_to_srgb8
from morph.errors import MorphInputError


def frame_path(pattern: str, frame: int) -> Path:
    """``name.####.exr`` -> ``name.0007.exr`` (the run of ``#`` sets the padding)."""
    return Path(re.sub(r"#+", lambda m: f"{frame:0{len(m.group(0))}d}", pattern, count=1))


def normalise_pattern(pattern: str) -> str:
    """Frame-number placeholders of other tools as a run of ``#``: ``%04d`` (printf, Nuke) and ``$F4``
    (Houdini) become ``####``."""
    pattern = re.sub(r"%0?(\d*)d", lambda m: "#" * int(m.group(1) or 1), str(pattern))
    return re.sub(r"\$F(\d?)", lambda m: "#" * int(m.group(1) or 1), pattern)


def check_pattern(pattern: str) -> str:
    if not re.search(r"#+", Path(pattern).name):
        raise MorphInputError(f"-o {pattern}: the file name needs a run of '#' for the frame number, e.g. name.####.exr")
    if not pattern.endswith(".exr"):
        raise MorphInputError(f"-o {pattern}: frames are OpenEXR files; the name must end in .exr")
    return pattern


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


def scene_hash(scene) -> str:
    """Fingerprint of a job: the scene file's bytes and every input file's bytes."""
    h = hashlib.sha256(Path(scene.path).read_bytes())
    for p in list(scene.meshes) + [t for t in scene.textures if t is not None]:
        # a missing input is reported by the mesh loader, with its own message
        h.update(Path(p).read_bytes() if Path(p).is_file() else f"missing:{p}".encode())
    return h.hexdigest()


def render_sequence(scene_path, pattern: str, frames_spec: str | None = None, extras_dir: Path | None = None,
                    *, frames: list[int] | None = None, overwrite: bool = False, progress: str = "plain",
                    log_dir: Path | None = None, stop=None) -> dict:
    """Render the requested frames to ``pattern`` as a resumable job (:mod:`render.job`); with
    ``extras_dir`` also previews, contact sheet, glTF, fit reports and swap jumps there (every frame is
    rendered then). ``frames`` (already selected) overrides ``frames_spec``. Returns a summary; raises
    :class:`render.job.FramesFailed` after the other frames when some failed."""
    import traceback

    from PIL import Image

    from morph import backend
    from morph.animate import fit_scene, write_gltf
    from morph.atomic import atomic_write, atomic_write_json, check_writable, clean_stale_temporaries
    from morph.frames import select_frames
    from morph.scene_file import load_scene

    from .denoise import denoise
    from .job import (FramesFailed, Interrupted, Progress, frame_is_complete, job_fingerprint, write_frame_log,
                      write_run_log)
    from .mitsuba_scene import MorphRenderer, ShownState, check_environment_maps
    from .passes import write_frame_exr
    from .scene_dict import scene_camera
    from .shots import blend_passes, centre_state, check_camera_outside, dissolve_weight, frame_states

    stop = stop or (lambda: None)
    started = time.time()
    phases = {}
    pattern = check_pattern(normalise_pattern(pattern))
    scene = load_scene(scene_path)
    check_environment_maps(scene.lights)
    frames = list(frames) if frames is not None else select_frames(scene.timeline, frames_spec)
    check_writable(frame_path(pattern, frames[0]), "frames")
    if extras_dir is not None:
        check_writable(extras_dir / "keyframes" / "x.json", "reports")
        overwrite = True
    folder = frame_path(pattern, frames[0]).parent
    name_re = re.compile("^" + re.sub(r"#+", lambda m: r"-?\d{%d,}" % len(m.group(0)),
                                      re.escape(Path(pattern).name).replace(r"\#", "#"), count=1) + "$")
    clean_stale_temporaries(folder, lambda name: bool(name_re.match(name)))
    log_dir = Path(log_dir) if log_dir is not None else folder / ".morph" / "logs"
    t0 = time.perf_counter()
    scene_sha = scene_hash(scene)
    fingerprint = job_fingerprint(scene_sha)
    report = Progress(progress, len(frames))
    todo = [f for f in frames if overwrite or not frame_is_complete(frame_path(pattern, f), fingerprint)]
    done = len(frames) - len(todo)
    for f in frames:                # a skipped frame keeps the log of the run that rendered it
        if f not in todo and not (log_dir / f"{frame_path(pattern, f).stem}.json").exists():
            write_frame_log(log_dir, frame_path(pattern, f), {"frame": f, "status": "skipped",
                                                             "reason": "complete for this job", "fingerprint": fingerprint})
    if done:
        report.status(f"{done} of {len(frames)} frames already complete for this job: skipped")
        report.frame(done, f"{done} frames skipped")
    out = {"frames": len(frames), "frame_numbers": frames, "rendered": [], "skipped": len(frames) - len(todo),
           "failed": [], "pattern": pattern, "mean_frame_s": 0.0}
    if not todo:
        out["seconds"] = time.perf_counter() - t0
        return out
    stop()
    phases["setup_s"] = time.perf_counter() - t0
    tp = time.perf_counter()
    fs = fit_scene(scene, None if extras_dir is None else extras_dir / "keyframes", cache_dir=folder / ".morph" / "fits",
                   stop=stop)
    phases["fit_s"] = time.perf_counter() - tp      # Mitsuba's import and the ray-casting kernels included
    stop()
    r = scene.render
    originals = [original_in_render_frame(m, k) for m, k in zip(fs.meshes, fs.keys)]
    check_camera_outside(fs, todo, originals)
    first, _ = centre_state(fs, todo[0])
    camera = scene_camera(scene.camera, first.camera, r.width, r.height, r.spp)
    ground = min(float(k.local[:, 1].min()) for k in fs.keys)
    tp = time.perf_counter()
    uv_layout = None
    if fs.textures:                     # texture morph: the lattice's UV-mapped twin with the blended texture
        from morph.texture_morph import uv_mesh
        uv_layout = (*uv_mesh(*fs.tracks[0].grid), first.texture)
    renderer = MorphRenderer(fs.faces, len(fs.keys[0].local), camera, ground, originals, scene.lights,
                             scene.ground, scene.material, r.max_depth, uv_layout)
    phases["scene_load_s"] = time.perf_counter() - tp
    settings = {"width": r.width, "height": r.height, "spp": r.spp, "quality": r.quality, "integrator": "path",
                "max_depth": r.max_depth, "filter": "box", "compression": r.compression, "denoise": r.denoise,
                "shutter": r.shutter, "subframes": r.subframes if r.shutter > 0 else 1,
                "lod": r.lod, "dissolve": r.dissolve, "texture_size": r.texture_size, "camera": scene.camera.model, "lights": [light.type for light in scene.lights] or ["default"],
                "material": scene.material.params()}
    software = backend.versions()
    ids = ",".join(f"{k}={v}" for k, v in renderer.id_names().items())
    previews, frame_times, jumps = [], [], {}
    report.status(f"rendering {len(todo)} frames")
    for f in todo:
        path = frame_path(pattern, f)
        tf = time.perf_counter()
        timings = {}
        try:
            stop()
            states, centre, ft = frame_states(fs, f)
            pos, nor, col = centre.positions, centre.normals, centre.colors
            passes = renderer.render_passes(states, f, r.spp, centre, stop=stop)
            dk, dw = dissolve_weight(scene.timeline, f, r.dissolve)
            shows = "original" if ft.keyframe is not None else "lattice"
            if dk is not None and ft.keyframe is None:
                # a dissolve: the same frame with the original of keyframe dk, mixed in
                orig = [ShownState(None, None, None, dk, s.camera) for s in states]
                other = renderer.render_passes(orig, f, r.spp, ShownState(None, None, None, dk, centre.camera), stop=stop)
                passes = blend_passes(passes, other, dw)
                shows = f"dissolve {dw:.3f} of the original of keyframe {dk}"
            timings["render_s"] = time.perf_counter() - tf
            if r.denoise != "off":
                td = time.perf_counter()
                clean = denoise(passes["rgba"][..., :3], passes["albedo"], passes["normal"])
                if r.denoise == "replace":
                    passes["rgba"] = np.concatenate([clean, passes["rgba"][..., 3:]], axis=-1)
                else:
                    passes["denoised"] = clean
                timings["denoise_s"] = time.perf_counter() - td
            seconds = time.perf_counter() - tf
            if extras_dir is not None and ft.keyframe is not None and ft.keyframe not in jumps:
                # the jump the swap causes: the same frame with the approximation instead, same seed
                approx = renderer.render_frame([ShownState(pos, nor, col, None, centre.camera, centre.texture)], f, r.spp)
                diff = np.abs(approx[..., :3] - passes["rgba"][..., :3]).max(axis=2)
                jumps[ft.keyframe] = {"frame": f, "mean_abs_rgb": float(diff.mean()),
                                      "pixels_over_0.05": float((diff > 0.05).mean()),
                                      "hausdorff_pct": fs.reports[ft.keyframe]["distance"]["hausdorff_pct"]}
            header = {"morph:frame": f, "morph:time": float(ft.morph_time), "morph:scene": str(scene_path),
                      "morph:scene_sha256": scene_sha, "morph:fingerprint": fingerprint,
                      "morph:shows": shows,
                      "morph:ids": ids, "morph:software": software, "morph:render": settings,
                      "morph:render_seconds": float(seconds)}
            stop()
            tw = time.perf_counter()
            write_frame_exr(path, passes, header, r.compression)
            timings["write_s"] = time.perf_counter() - tw
        except Interrupted:
            write_frame_log(log_dir, path, {"frame": f, "status": "interrupted", "timings": timings,
                                            "fingerprint": fingerprint})
            raise
        except Exception as exc:       # one frame failed: say so, log it, go on with the others
            out["failed"].append(f)
            write_frame_log(log_dir, path, {"frame": f, "status": "failed", "timings": timings,
                                            "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(),
                                            "fingerprint": fingerprint})
            done += 1
            report.frame(done, f"frame {f} FAILED: {type(exc).__name__}: {exc}")
            continue
        timings["total_s"] = time.perf_counter() - tf
        frame_times.append(timings["total_s"])
        out["rendered"].append(f)
        write_frame_log(log_dir, path, {"frame": f, "status": "done", "timings": timings, "fingerprint": fingerprint})
        if extras_dir is not None:
            srgb = linear_to_srgb8(passes.get("denoised", passes["rgba"][..., :3]))   # the preview shows the denoised picture
            atomic_write(path.with_suffix(".png"), lambda tmp: Image.fromarray(srgb).save(tmp, format="PNG"))
            previews.append(srgb)
        done += 1
        report.frame(done, f"frame {f} {seconds:.2f} s -> {path}")
    out["seconds"] = time.perf_counter() - t0
    out["mean_frame_s"] = float(np.mean(frame_times)) if frame_times else 0.0
    # one record per run beside the frame logs: where the time went (farm overhead per chunk)
    write_run_log(log_dir, {"started_epoch": started, "phases": phases, "frames": out["rendered"],
                            "frame_seconds": frame_times, "failed": out["failed"], "seconds": out["seconds"],
                            "fingerprint": fingerprint})
    if out["failed"]:
        raise FramesFailed(f"{len(out['failed'])} of {len(frames)} frames failed: "
                           f"{','.join(map(str, out['failed']))} (logs in {log_dir})")
    if extras_dir is not None:
        atomic_write_json(extras_dir / "swap_jumps.json", {str(k): v for k, v in sorted(jumps.items())})
        for k, j in sorted(jumps.items()):
            _progress(f"[swap] keyframe {k} (frame {j['frame']}): original vs approximation differ by "
                      f"{j['mean_abs_rgb']:.4f} mean |RGB|, {100 * j['pixels_over_0.05']:.1f}% of pixels by > 0.05; "
                      f"largest distance {j['hausdorff_pct']:.2f}% of the diagonal")
        sheet = extras_dir / "contact_sheet.png"
        atomic_write(sheet, lambda tmp: Image.fromarray(contact_sheet(previews)).save(tmp, format="PNG"))
        write_gltf(extras_dir / "morph.glb", fs)
        out.update(contact_sheet=str(sheet), gltf=str(extras_dir / "morph.glb"))
    return out


def run_demo(scene_path: str | Path, out_dir: str | Path, frames_spec: str | None = None) -> dict:
    """The README's main job: frames, previews, contact sheet, glTF and reports under ``out_dir``."""
    out = Path(out_dir)
    pattern = str(out / "frames" / "morph.####.exr")
    res = render_sequence(scene_path, pattern, frames_spec, extras_dir=out)
    from .preview import display_frames, write_movie
    write_movie(out / "morph.mp4", display_frames([frame_path(pattern, f) for f in res["frame_numbers"]]), 24.0)
    res["frames_dir"] = str(out / "frames")
    res["movie"] = str(out / "morph.mp4")
    return res
