"""``morph animate``: fit every keyframe of a scene, interpolate per frame, write meshes.

Outputs in the output folder:

* ``frames/morph.####.ply``: each requested frame's lattice (positions, normals, 8-bit sRGB colours,
  UVs; see :mod:`morph.export`), written atomically;
* ``morph.glb``: one glTF 2.0 file other tools open: the first keyframe's lattice as the base mesh, one
  morph target per further keyframe (the lattices share topology, which is what morph targets need),
  and an animation of the morph weights that plays the whole timeline at ``fps``. Colours are those of
  the first keyframe (glTF morph targets cannot carry colours portably);
* ``keyframes/NN_name.json``: the fit report of each keyframe;
* with ``--usd NAME.usdc``: a USD file with the points, normals and colours time-sampled per frame
  (:mod:`morph.usd_export`).

Shapes are interpolated in each keyframe's normalised frame (:mod:`morph.interpolate`), so models of
very different sizes morph into each other at one scale.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from .atomic import atomic_write, atomic_write_json, check_writable
from .export import export_mesh
from .gltf import GlbBuilder
from .errors import MorphInputError
from .interpolate import Keyframe
from .part_morph import GROWN_SCALE
from .scene_file import Scene


@dataclass(frozen=True, eq=False)
class FittedScene:
    scene: Scene
    keys: tuple            # Keyframe per model
    faces: np.ndarray
    reports: tuple         # fit report per keyframe (None where not measured)
    meshes: tuple = ()     # the source models as fitted (after yaw), for swapping in the originals
    tracks: tuple = ()     # PartTrack per canonical part (morph.part_morph)
    textures: tuple = ()   # texture morph: linear (h, w, 3) per keyframe in the lattice's layout
    cache_dir: Path | None = None   # fits' cache folder, also for the in-between corrections

    @cached_property
    def player(self):
        from .part_morph import TrackPlayer
        # the correction is solved against the blended shading normals (morph/inbetween.py)
        return TrackPlayer(self.tracks, untangle=self.scene.untangle and self.scene.normals == "blend",
                           cache_dir=self.cache_dir)


def progress(msg: str) -> None:
    """One progress line on stderr (stdout stays for results)."""
    print(msg, file=sys.stderr, flush=True)


def source_sha256(path: Path, texture=None) -> str:
    """The bytes of a keyframe's mesh and bound texture, hashed (once per keyframe)."""
    import hashlib

    h = hashlib.sha256(Path(path).read_bytes())
    if texture is not None:
        h.update(Path(texture).read_bytes())
    return h.hexdigest()


def fit_key(source: str, yaw: float, settings, part: str = "") -> str:
    """What a part's fit depends on: the source bytes (:func:`source_sha256`), the yaw, the fit settings,
    the part (split, name and frame; empty for a whole model) and the morph version."""
    import hashlib
    from importlib import metadata

    from .config import to_dict

    try:
        version = metadata.version("morph")
    except metadata.PackageNotFoundError:
        version = "unknown"
    return hashlib.sha256(json.dumps({"source": source, "yaw": yaw, "fit": to_dict(settings), "part": part,
                                      "morph": version}, sort_keys=True, default=str).encode()).hexdigest()


def _fit_part(mesh, settings, cache_file, label, report_path, frame=None):
    """Fit one part (or load it from the cache); returns ``(lattice, report or None)``. With ``frame``
    (a world :class:`~morph.parts.PartFrame`) the part is fitted in its own coordinates, so the lattice
    is laid out the same way relative to the part in every keyframe, then placed back in the world
    (the cache keeps it placed)."""
    from dataclasses import replace

    from .fit import fit
    from .lattice_file import load_lattice, save_lattice
    from .mesh_io import SourceMesh
    from .report import fit_report

    if cache_file is not None and cache_file.is_file():
        try:
            lattice = load_lattice(cache_file)
            progress(f"{label}: cached ({cache_file.name[:12]})")
            return lattice, None
        except Exception:          # a damaged cache entry is fitted again
            pass
    fitted = mesh if frame is None else SourceMesh(**{**mesh.__dict__, "vertices": frame.to_local(mesh.vertices),
                                                     "normals": mesh.normals @ frame.rotation})
    res = fit(fitted, settings)
    lattice = res.lattice if frame is None else replace(
        res.lattice, positions=frame.to_world(res.lattice.positions), normals=res.lattice.normals @ frame.rotation.T)
    if cache_file is not None:
        cache_file.parent.mkdir(parents=True, exist_ok=True)
        save_lattice(cache_file, lattice)
    seconds = res.stats.timings_ms["total"] / 1e3
    if report_path is None:
        progress(f"{label}: {seconds:.1f} s")
        return lattice, None
    rep = fit_report(fitted, res.lattice, res.stats)
    atomic_write_json(report_path, rep)
    progress(f"{label}: chamfer {rep['distance']['chamfer_pct']:.3f}% of the diagonal, {seconds:.1f} s")
    return lattice, rep


def _pair(scene, meshes, splits, where):
    """Canonical part names per keyframe, ``[{model part name: canonical name}]``: the names after
    ``[keyframe.rename]``; with ``pairing = "auto"`` each model's parts take the names of the previous
    model's parts they overlap best (:func:`morph.parts.auto_pairs`)."""
    from .parts import PartFrame, auto_pairs, bbox_frame

    canon = []
    for k, parts in enumerate(splits):
        rename = scene.renames[k] if scene.renames else {}
        for old in rename:
            if old not in parts:
                raise MorphInputError(f"{where}: keyframe[{k}].rename.{old}: {scene.meshes[k].name} has no part "
                                      f"{old!r} (its parts: {', '.join(parts)})")
        canon.append({name: rename.get(name, name) for name in parts})

    def normalised(k):
        lo, hi = meshes[k].bounds
        centre, diag = 0.5 * (lo + hi), meshes[k].diagonal
        out = {}
        for name, part in splits[k].items():
            f = bbox_frame(part.vertices)
            out[canon[k][name]] = PartFrame((f.origin - centre) / diag, f.rotation, f.scale / diag)
        return out

    if scene.pairing == "auto":
        for k in range(1, len(splits)):
            here = normalised(k)
            by_model = {canon[k][n]: n for n in splits[k]}
            pairs = auto_pairs(normalised(k - 1), here)
            for c_here, c_prev in pairs.items():
                canon[k][by_model[c_here]] = c_prev
    return canon


def fit_scene(scene: Scene, report_dir: Path | None = None, cache_dir: Path | None = None, stop=None) -> FittedScene:
    """Fit every part of every keyframe and pair them into tracks (:mod:`morph.part_morph`). The fit
    reports (seconds of exact distance queries each) are only measured when ``report_dir`` asks for
    them; a render node that just needs the lattices skips them.

    With ``cache_dir`` (and no reports), each fitted lattice is kept there as a lattice file named by
    :func:`fit_key`, and later runs load it instead of fitting again: the chunks of a farm job fit
    once between them. A fit is deterministic, so a cached lattice is the one a fit would give. The
    player keeps its in-between corrections there too (:func:`morph.inbetween.cached_path`).
    ``stop()`` is called between fits (a farm's SIGTERM lands there)."""
    from dataclasses import replace

    from .lattice import lattice_faces, rotation_from_euler_deg
    from .mesh_io import SourceMesh, load_mesh
    from .part_morph import PartTrack, concatenated_faces, tracks_state
    from .parts import PartFrame, frame_of, node_frame, principal_frame, split_parts

    where = str(scene.path)
    meshes, splits = [], []
    for k, (path, tex, yaw) in enumerate(zip(scene.meshes, scene.textures, scene.yaws)):   # validate all inputs first
        mesh = load_mesh(path, texture=tex)
        if yaw:
            r = rotation_from_euler_deg([0.0, yaw, 0.0])
            turn = np.eye(4)
            turn[:3, :3] = r
            info = {**mesh.info, "node_transforms": {k: (turn @ np.asarray(t)).tolist()
                                                     for k, t in mesh.info.get("node_transforms", {}).items()}}
            mesh = SourceMesh(**{**mesh.__dict__, "vertices": mesh.vertices @ r.T, "normals": mesh.normals @ r.T,
                                 "info": info})
        meshes.append(mesh)
        mode = scene.splits[k] if scene.splits else "whole"
        splits.append(split_parts(mesh, mode, f"{where}: keyframe[{k}].parts"))
    canon = _pair(scene, meshes, splits, where)
    names = list(dict.fromkeys(c for per in canon for c in per.values()))
    specs = {p.name: p for p in scene.part_specs}
    for i, p in enumerate(scene.part_specs):
        for key, value in (("name", p.name), ("parent", p.parent), ("grow_from", p.grow_from)):
            if value is not None and value not in names:
                raise MorphInputError(f"{where}: part[{i}].{key}: no keyframe has a part {value!r} "
                                      f"(parts: {', '.join(names)})")
    for n in names:                          # parents form a tree
        seen, p = {n}, specs.get(n)
        while p is not None and p.parent is not None:
            if p.parent in seen:
                raise MorphInputError(f"{where}: part {n!r}: its parents form a cycle")
            seen.add(p.parent)
            p = specs.get(p.parent)
    for k, per in enumerate(canon):
        dup = [c for c in per.values() if list(per.values()).count(c) > 1]
        if dup:
            raise MorphInputError(f"{where}: keyframe[{k}]: two parts pair as {dup[0]!r}; rename one")

    # fit: lattices[k][canonical name]
    lattices, reports = [], []
    total = sum(len(p) for p in splits)
    done = 0
    for k, (path, parts) in enumerate(zip(scene.meshes, splits)):
        here, reps = {}, {}
        source = source_sha256(path, scene.textures[k]) if cache_dir is not None and report_dir is None else None
        for name, part in parts.items():
            if stop is not None:
                stop()
            c = canon[k][name]
            spec = specs.get(c)
            settings = scene.fits[k]
            if spec is not None and (spec.rows or spec.cols):
                settings = replace(settings, rows=spec.rows or settings.rows, cols=spec.cols or settings.cols)
            kind = spec.frame if spec is not None else "bbox"
            cache_file = None
            if source is not None:
                part_id = "" if len(parts) == 1 and kind == "bbox" else f"{scene.splits[k]}:{name}:{kind}"
                cache_file = Path(cache_dir) / f"{fit_key(source, scene.yaws[k], settings, part_id)}.npz"
            done += 1
            label = f"[fit {done}/{total}] {path.name}" + ("" if len(parts) == 1 else f" {name}")
            rp = None if report_dir is None else report_dir / (f"{k:02d}_{path.stem}.json" if len(parts) == 1
                                                               else f"{k:02d}_{path.stem}_{name}.json")
            frame_w = None
            if kind == "principal":
                frame_w = principal_frame(part.vertices)
            elif kind == "node":
                transforms = meshes[k].info.get("node_transforms", {})
                if name not in transforms:
                    raise MorphInputError(f"{where}: part {c!r}: frame = \"node\" needs a part that is a node of "
                                          f"the file (split keyframe[{k}] with parts = \"objects\")")
                frame_w = node_frame(transforms[name], np.zeros(3), 1.0)
            here[c], reps[c] = _fit_part(part, settings, cache_file, label, rp, frame_w)
        lattices.append(here)
        if report_dir is None:
            reports.append(None)
        elif len(here) == 1:
            reports.append(next(iter(reps.values())))
        else:   # the largest distance of the parts, each relative to its part's own diagonal
            reports.append({"parts": reps, "distance": {
                "hausdorff_pct": max(r["distance"]["hausdorff_pct"] for r in reps.values()),
                "chamfer_pct": max(r["distance"]["chamfer_pct"] for r in reps.values())}})

    # normalise each model by the bounding box of its lattices
    norms = []
    for here in lattices:
        allp = np.concatenate([lat.positions for lat in here.values()])
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        norms.append((0.5 * (lo + hi), float(np.linalg.norm(hi - lo))))
    from .lattice import lod_indices

    lod = scene.render.lod
    tracks = []
    for n in names:
        spec = specs.get(n)
        kind = spec.frame if spec is not None else "bbox"
        per = []
        for k, here in enumerate(lattices):
            if n not in here:
                per.append(None)
                continue
            lat = here[n]
            centre, scale = norms[k]
            keep = lod_indices(lat.rows, lat.cols, lod)[0] if lod > 1 else slice(None)
            p = (lat.positions[keep] - centre) / scale
            if len(names) == 1 and kind == "bbox":
                frame = PartFrame(np.zeros(3), np.eye(3), 1.0)     # a whole model: its normalised frame
            elif kind == "node":           # the fit loop checked that the part is a node of the file
                model_name = next(m for m, c in canon[k].items() if c == n)
                frame = node_frame(meshes[k].info["node_transforms"][model_name], centre, scale)
            else:
                frame = frame_of(p, kind)
            per.append((frame.to_local(p), lat.colors[keep], lat.normals[keep] @ frame.rotation, frame, lat))
        shapes = [x for x in per if x is not None]
        res = {(x[4].rows, x[4].cols) for x in shapes}
        if len(res) > 1:
            raise MorphInputError(f"{where}: part {n!r}: lattices of different resolutions {sorted(res)} cannot be paired")
        r0, c0 = shapes[0][4].rows, shapes[0][4].cols
        grid = lod_indices(r0, c0, lod)[1:] if lod > 1 else (r0, c0)
        faces = lattice_faces(*grid)
        local, colors, normals, frames, present = [], [], [], [], []
        for k, x in enumerate(per):
            if x is not None:
                local.append(x[0]), colors.append(x[1]), normals.append(x[2]), frames.append(x[3]), present.append(True)
                continue
            # absent here: a point at its place in the nearest keyframe that has it, or at grow_from's origin
            near = min((j for j, y in enumerate(per) if y is not None), key=lambda j: abs(j - k))
            y = per[near]
            origin = y[3].origin
            if spec is not None and spec.grow_from is not None and spec.grow_from in lattices[k]:
                gl = lattices[k][spec.grow_from]
                origin = frame_of((gl.positions - norms[k][0]) / norms[k][1], "bbox").origin
            local.append(y[0]), colors.append(y[1]), normals.append(y[2]), present.append(False)
            frames.append(PartFrame(origin, y[3].rotation, GROWN_SCALE))
        tracks.append(PartTrack(n, faces, tuple(local), tuple(colors), tuple(normals), tuple(frames), tuple(present),
                                0.0 if spec is None else spec.start, 1.0 if spec is None else spec.end, None,
                                tuple(grid)))
    index = {t.name: i for i, t in enumerate(tracks)}
    tracks = [replace(t, parent=index.get(specs[t.name].parent) if t.name in specs and specs[t.name].parent else None)
              for t in tracks]
    faces = concatenated_faces(tracks)
    keys = []
    for k in range(len(lattices)):
        seg, u = (k, 0.0) if k < len(lattices) - 1 else (k - 1, 1.0)
        pos, col, nor = tracks_state(tracks, seg, u)
        keys.append(Keyframe(pos, col, nor, norms[k][0], norms[k][1]))
    textures = ()
    size = scene.render.texture_size
    if size:
        if len(tracks) != 1:
            raise MorphInputError(f"{where}: render.texture_size: the texture morph needs whole models "
                                  f"(one part each); this scene has {len(tracks)} parts")
        from .texture_morph import resample_texture
        textures = []
        for k, here in enumerate(lattices):
            lat = next(iter(here.values()))
            textures.append(resample_texture(meshes[k], lat.positions, lat.rows, lat.cols, size, max(size // 2, 1)))
            progress(f"[texture {k + 1}/{len(lattices)}] {scene.meshes[k].name}: {size}x{max(size // 2, 1)} texels")
    return FittedScene(scene, tuple(keys), faces, tuple(reports), tuple(meshes), tuple(tracks), tuple(textures),
                       None if cache_dir is None else Path(cache_dir))


def texture_state(fs: FittedScene, frame: int):
    """The texture-morph image of ``frame``: the keyframes' textures cross-blended (None without)."""
    if not fs.textures:
        return None
    from .part_morph import part_time

    ft = fs.scene.timeline.at(frame)
    b = min(ft.segment + 1, len(fs.textures) - 1)
    t = part_time(fs.tracks[0], ft.u) if b != ft.segment else 0.0
    return (1 - t) * fs.textures[ft.segment] + t * fs.textures[b]


def _report_paths(fs: FittedScene) -> None:
    """One progress line per in-between correction the player has just solved (morph/inbetween.py)."""
    for i, segment in fs.player.take_solved():
        st = fs.player.paths[(i, segment)].stats
        where = f"in-between correction, part {fs.tracks[i].name!r}, segment {segment + 1}"
        if "skipped" in st:
            progress(f"warning: {where}: not applied: the plain blend flips {st['flipped_faces']} triangles "
                     f"({st['skipped']}; the fitted lattices crumple, see their fit reports)")
        else:
            how = "cached" if st.get("cached") else f"{st['time_ms'] / 1e3:.1f} s"
            progress(f"{where}: {st['flipped_faces']} triangles folded by the plain blend, {st['rows']} points "
                     f"corrected (at most {st['max_offset_pct']}% of the size), {st['samples']} samples, {how}")


def frame_state(fs: FittedScene, frame: int):
    """Positions, colours, normals of ``frame`` (normalised frame), and its :class:`FrameTime`."""
    ft = fs.scene.timeline.at(frame)
    pos, col, nor = fs.player.state(ft.segment, ft.u)
    _report_paths(fs)
    if fs.scene.normals == "blend":
        nor = fs.player.blend_geometric_normals()
    return pos.copy(), col.copy(), nor.copy(), ft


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


def animate(scene: Scene, frames: list[int], out_dir: str | Path, usd: str | None = None) -> dict:
    out = Path(out_dir)
    if usd is not None:
        from .usd_export import check_usd_path
        check_usd_path(usd)
    check_writable(out / "frames" / "x.ply", "frames")
    check_writable(out / "keyframes" / "x.json", "reports")
    fs = fit_scene(scene, out / "keyframes")
    for n, f in enumerate(frames, 1):
        pos, col, nor, _ = frame_state(fs, f)
        export_mesh(out / "frames" / f"morph.{f:04d}.ply", pos, fs.faces, nor, col)
        progress(f"[animate] frame {f} ({100 * n // len(frames)}%)")
    glb = write_gltf(out / "morph.glb", fs)
    res = {"frames": len(frames), "frames_dir": str(out / "frames"), "gltf": str(glb), "fitted": fs}
    if usd is not None:
        from .usd_export import write_usd
        res["usd"] = str(write_usd(out / usd, fs, frames))
    return res
