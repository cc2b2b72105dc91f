"""The scene file (TOML): one whole morph sequence. Later stages add tables (render, farm).

::

    [fit]                      # FitSettings for every keyframe (morph/settings.py); rows and cols
    rows = 64                  # are the lattice resolution all keyframes share
    cols = 128

    [timeline]
    frames_per_segment = 12    # frames from one keyframe to the next
    hold = 1                   # frames each keyframe is shown
    start = 1                  # number of the first frame (1001 as in film)
    easing = "smoothstep"      # linear | smoothstep | ease_in | ease_out | ease_in_out | cubic_bezier
    bezier = [0.25, 0.1, 0.25, 1.0]
    normals = "blend"          # blend | interpolated: in-between shading normals (morph/part_morph.py)
    untangle = true            # correct in-betweens where the linear blend folds (morph/inbetween.py)

    [render]                   # and [camera], [[light]], [ground], [material]: morph/render_settings.py
    quality = "preview"
    width = 256
    height = 192

    [[keyframe]]               # two or more, in order
    mesh = "$MORPH_ASSETS/khronos_duck/Duck.glb"    # environment variables are expanded
    texture = "..."            # optional: bind a base-colour texture the file does not reference
    yaw = -90.0                # degrees about +Y applied before fitting (face the models the same way)
    [keyframe.fit]             # optional per-keyframe overrides of [fit] (same rows and cols)
    parts = "materials"        # whole (default) | objects | materials | components (morph/parts.py)
    [keyframe.rename]          # optional: pair this model's part "Body" with the others' "Skin"
    Body = "Skin"

    [parts]
    pairing = "name"           # name | auto (by the overlap of normalised part frames)

    [[part]]                   # optional, per canonical part name (morph/part_morph.py)
    name = "Eyes"
    start = 0.5                # part scenario: morphs during the second half of each segment
    end = 1.0
    parent = "Skin"            # its frame follows the Skin's (paper Fig. 9)
    grow_from = "Skin"         # where it grows from in a model that lacks it
    frame = "principal"        # bbox (default) | principal | node (the file's node transform)
    rows = 32                  # its own lattice resolution (default: [fit])
    cols = 64

Relative paths are relative to the scene file's folder. Every key is validated: an unknown key, a wrong
type or an out-of-range value is one line naming the file, the key and the problem.
"""

from __future__ import annotations

import dataclasses
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from . import config
from .errors import MorphInputError
from .render_settings import CameraSpec, GroundSpec, LightSpec, MaterialSpec, RenderSpec, apply_quality, ENVIRONMENT_LIGHTS
from .parts import SPLITS
from .part_morph import NORMALS
from .settings import FitSettings
from .timeline import EASINGS, Timeline


@dataclass(frozen=True)
class KeyframeSpec:
    mesh: str = field(metadata={"doc": "mesh file; $VARIABLES are expanded, relative to the scene file"})
    texture: str | None = field(default=None, metadata={"doc": "base-colour texture to bind"})
    yaw: float = field(default=0.0, metadata={"doc": "rotation about +Y in degrees before fitting", "range": (-360.0, 360.0)})
    fit: dict = field(default_factory=dict, metadata={"doc": "overrides of [fit] for this keyframe"})
    parts: str = field(default="whole", metadata={"doc": "split into parts by", "choices": SPLITS})
    rename: dict = field(default_factory=dict, metadata={"doc": "this model's part name -> the name it pairs by"})


@dataclass(frozen=True)
class PartSpec:
    name: str = field(metadata={"doc": "canonical part name (after rename)"})
    start: float = field(default=0.0, metadata={"doc": "share of each segment when the part starts morphing", "range": (0.0, 1.0)})
    end: float = field(default=1.0, metadata={"doc": "share of each segment when it is done", "range": (0.0, 1.0)})
    parent: str | None = field(default=None, metadata={"doc": "part whose frame this part's frame follows"})
    grow_from: str | None = field(default=None, metadata={"doc": "where a missing part grows from: this part's origin"})
    frame: str = field(default="bbox", metadata={"doc": "coordinate frame", "choices": ("bbox", "principal", "node")})
    rows: int | None = field(default=None, metadata={"doc": "lattice rings of this part", "range": (2, 4096)})
    cols: int | None = field(default=None, metadata={"doc": "points per ring of this part", "range": (3, 8192)})

    def validate(self, where: str) -> None:
        if self.end < self.start:
            raise MorphInputError(f"{where}.end: {self.end} comes before start {self.start}")


@dataclass(frozen=True)
class PartsSpec:
    pairing: str = field(default="name", metadata={"doc": "name: by part name (after rename); auto: by the overlap "
                                                        "of normalised part frames", "choices": ("name", "auto")})


@dataclass(frozen=True)
class TimelineSpec:
    frames_per_segment: int = field(default=12, metadata={"doc": "frames from one keyframe to the next", "range": (1, 100000)})
    hold: int = field(default=1, metadata={"doc": "frames each keyframe is shown", "range": (1, 100000)})
    easing: str = field(default="smoothstep", metadata={"doc": "easing curve", "choices": EASINGS})
    bezier: tuple[float, float, float, float] = field(default=(0.25, 0.1, 0.25, 1.0), metadata={
        "doc": "cubic_bezier control points x1, y1, x2, y2 (x in 0..1)"})
    start: int = field(default=1, metadata={"doc": "number of the first frame (e.g. 1001)", "range": (-10 ** 7, 10 ** 7)})
    normals: str = field(default="blend", metadata={
        "doc": "in-between normals: blend (the keyframes' normals turning into the lattice's own in mid-morph) "
               "or interpolated (the keyframes' normals, renormalised)", "choices": NORMALS})
    untangle: bool = field(default=True, metadata={
        "doc": "correct the in-between lattices where the linear blend folds (with blend normals; morph/inbetween.py)"})


@dataclass(frozen=True)
class SceneSpec:
    fit: dict = field(default_factory=dict, metadata={"doc": "[fit] table shared by all keyframes"})
    timeline: TimelineSpec = field(default_factory=TimelineSpec, metadata={"doc": "timing"})
    render: RenderSpec = field(default_factory=RenderSpec, metadata={"doc": "image settings"})
    camera: CameraSpec = field(default_factory=CameraSpec, metadata={"doc": "camera and its animation"})
    light: list[LightSpec] = field(default_factory=tuple, metadata={"doc": "lights (default: sky and key light)"})
    ground: GroundSpec = field(default_factory=GroundSpec, metadata={"doc": "ground plane"})
    material: MaterialSpec = field(default_factory=MaterialSpec, metadata={"doc": "surface material"})
    parts: PartsSpec = field(default_factory=PartsSpec, metadata={"doc": "how parts are paired"})
    part: list[PartSpec] = field(default_factory=tuple, metadata={"doc": "per-part timing, parent, frame, resolution"})
    keyframe: list[KeyframeSpec] = field(default_factory=tuple, metadata={"doc": "two or more models"})


@dataclass(frozen=True)
class Scene:
    """A validated scene: resolved keyframe paths and their fit settings, the timeline, render settings."""

    path: Path
    meshes: tuple
    textures: tuple
    yaws: tuple
    fits: tuple
    timeline: Timeline
    render: RenderSpec
    camera: CameraSpec = CameraSpec()
    lights: tuple = ()
    ground: GroundSpec = GroundSpec()
    material: MaterialSpec = MaterialSpec()
    splits: tuple = ()              # per keyframe: whole | objects | materials | components
    renames: tuple = ()             # per keyframe: {part name in the model: canonical name}
    part_specs: tuple = ()          # PartSpec per named part
    pairing: str = "name"
    normals: str = "blend"          # in-between normals (timeline.normals; morph/part_morph.py)
    untangle: bool = True           # in-between correction (timeline.untangle; morph/inbetween.py)


def _resolve(value: str, base: Path, where: str) -> Path:
    for name in re.findall(r"\$\{?([A-Za-z_][A-Za-z0-9_]*)\}?", value):
        if name not in os.environ:
            raise MorphInputError(f"{where}: uses ${name}, which is not set")
    p = Path(os.path.expandvars(value))
    return p if p.is_absolute() else base / p


def load_scene(path: str | Path) -> Scene:
    path = Path(path)
    where = f"{path}"
    table = config.load_toml(path)
    if "render" in table:
        table["render"] = apply_quality(table["render"], f"{where}: render")
    spec = config.parse(table, SceneSpec, where)
    if len(spec.keyframe) < 2:
        raise MorphInputError(f"{where}: keyframe: a morph needs two or more keyframes, got {len(spec.keyframe)}")
    tl = spec.timeline
    if tl.easing == "cubic_bezier" and not (0 <= tl.bezier[0] <= 1 and 0 <= tl.bezier[2] <= 1):
        raise MorphInputError(f"{where}: timeline.bezier: x1 and x2 must be in 0..1, got {list(tl.bezier)}")
    shared = config.parse(spec.fit, FitSettings, f"{where}: fit")
    fits, meshes, textures, yaws = [], [], [], []
    for i, k in enumerate(spec.keyframe):
        kw = f"{where}: keyframe[{i}]"
        merged = {**spec.fit, **k.fit}
        fit = config.parse(merged, FitSettings, f"{kw}.fit")
        if (fit.rows, fit.cols) != (shared.rows, shared.cols):
            raise MorphInputError(f"{kw}.fit: a {fit.rows}x{fit.cols} lattice cannot be paired with the "
                                  f"{shared.rows}x{shared.cols} lattices of the other keyframes")
        fits.append(fit)
        meshes.append(_resolve(k.mesh, path.parent, f"{kw}.mesh"))
        textures.append(None if k.texture is None else _resolve(k.texture, path.parent, f"{kw}.texture"))
        yaws.append(k.yaw)
    timeline = Timeline(len(spec.keyframe), tl.frames_per_segment, tl.hold, tl.easing, tuple(tl.bezier), tl.start)
    envs = [i for i, light in enumerate(spec.light) if light.type in ENVIRONMENT_LIGHTS]
    if len(envs) > 1:
        raise MorphInputError(f"{where}: light[{envs[1]}]: a scene takes one environment light (sunsky, envmap "
                              f"or constant); light[{envs[0]}] is one already")
    lights = []
    for i, light in enumerate(spec.light):
        if light.file is not None:
            f = _resolve(light.file, path.parent, f"{where}: light[{i}].file")
            if not f.is_file():
                raise MorphInputError(f"{where}: light[{i}].file: {f}: no such file")
            light = dataclasses.replace(light, file=str(f))
        lights.append(light)
    for i, k in enumerate(spec.camera.key):
        if not timeline.start <= k.frame <= timeline.last:
            raise MorphInputError(f"{where}: camera.key[{i}].frame: {k.frame} is outside the timeline "
                                  f"({timeline.start}-{timeline.last})")
    names = [p.name for p in spec.part]
    dup = [n for n in names if names.count(n) > 1]
    if dup:
        raise MorphInputError(f"{where}: part: {dup[0]!r} is listed twice")
    for i, k in enumerate(spec.keyframe):
        for old, new in k.rename.items():
            if not isinstance(new, str):
                raise MorphInputError(f"{where}: keyframe[{i}].rename.{old}: expected a part name, got {new!r}")
    return Scene(path, tuple(meshes), tuple(textures), tuple(yaws), tuple(fits), timeline, spec.render,
                 spec.camera, tuple(lights), spec.ground, spec.material,
                 tuple(k.parts for k in spec.keyframe), tuple(dict(k.rename) for k in spec.keyframe),
                 tuple(spec.part), spec.parts.pairing, tl.normals, tl.untangle)
