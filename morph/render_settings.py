"""The render tables of a scene file: ``[render]``, ``[camera]``, ``[[light]]``, ``[ground]``, ``[material]``.

Pure data and arithmetic (no Mitsuba): :mod:`render.scene_dict` turns these into the scene dict.

::

    [render]
    quality = "preview"        # preview | final: defaults for spp, max_depth, subframes (below)
    width = 256                # any key given here overrides the preset
    height = 192
    spp = 16
    max_depth = 6              # path length
    compression = "zip"        # zip | piz (lossless)
    denoise = "layer"          # layer | replace | off
    shutter = 0.0              # motion blur: open shutter as a fraction of a frame (0.5 = 180 degrees); 0 = off
    subframes = 8              # sub-frame renders averaged when shutter > 0 (spp split between them)
    texture_size = 512         # texture morph: 512x256 texels per keyframe cross-blend (0 = vertex colours)
    lod = 1                    # level of detail: every lod-th ring and point of the lattices (also animate)
    dissolve = 0               # frames around each keyframe that cross-fade original and approximation

    [camera]
    model = "perspective"      # perspective | thinlens (depth of field)
    eye = [0.0, 0.25, 1.5]     # in the keyframes' normalised frame: models are centred, diagonal 1
    target = [0.0, -0.02, 0.0]
    up = [0.0, 1.0, 0.0]
    fov = 38.0                 # horizontal, degrees
    aperture_radius = 0.02     # thinlens only
    focus_distance = 0.0       # thinlens only; 0 = the distance from eye to target
    orbit = 0.0                # turntable: degrees about `up` through the target over the whole sequence
    [[camera.key]]             # optional animation: eye, target, fov at frames (linear in between)
    frame = 1
    eye = [0.0, 0.25, 1.5]

    [[light]]                  # none given: a constant sky and an area key light
    type = "sunsky"            # sunsky | envmap | area | constant (at most one of sunsky/envmap/constant)
    sun_elevation = 40.0       # sunsky: degrees above the horizon
    sun_azimuth = 30.0         # sunsky: degrees from +Z towards +X
    turbidity = 3.0            # sunsky
    file = "studio.exr"        # envmap: latitude-longitude EXR or HDR; relative to the scene file
    yaw = 0.0                  # envmap: rotation about +Y, degrees
    position = [-1.5, 2.5, 2]  # area: centre of the square light, facing `target`
    size = 1.2                 # area: edge length
    color = [1.0, 1.0, 1.0]    # linear RGB, multiplied by `intensity`
    intensity = 1.0

    [ground]
    enabled = true
    color = [0.5, 0.5, 0.5]    # linear albedo

    [material]                 # principled BSDF for the morphing model and the originals; the base
    preset = "satin"           # colour is always the lattice colours / the models' own textures
    roughness = 0.45           # clay | satin | plastic | skin | metal; keys given override the preset
    metallic = 0.0
    specular = 0.4
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import MorphInputError

#: ``[render] quality``: defaults a preset gives (any key in the table overrides them)
QUALITY = {
    "preview": {"spp": 16, "max_depth": 6, "subframes": 4},
    "final": {"spp": 256, "max_depth": 12, "subframes": 16},
}

#: ``[material] preset``: principled BSDF parameters
MATERIALS = {
    "satin": {"roughness": 0.45, "metallic": 0.0, "specular": 0.4},
    "clay": {"roughness": 0.8, "metallic": 0.0, "specular": 0.2},
    "plastic": {"roughness": 0.25, "metallic": 0.0, "specular": 0.5},
    "skin": {"roughness": 0.55, "metallic": 0.0, "specular": 0.35},
    "metal": {"roughness": 0.3, "metallic": 1.0, "specular": 0.5},
}

LIGHTS = ("sunsky", "envmap", "area", "constant")
ENVIRONMENT_LIGHTS = ("sunsky", "envmap", "constant")

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class RenderSpec:
    quality: str = field(default="preview", metadata={"doc": "preset for spp, max_depth, subframes", "choices": tuple(QUALITY)})
    width: int = field(default=256, metadata={"doc": "image width", "range": (1, 16384)})
    height: int = field(default=192, metadata={"doc": "image height", "range": (1, 16384)})
    spp: int = field(default=16, metadata={"doc": "samples per pixel", "range": (1, 1 << 16)})
    max_depth: int = field(default=6, metadata={"doc": "longest path (bounces + 1)", "range": (1, 1024)})
    compression: str = field(default="zip", metadata={"doc": "lossless EXR compression", "choices": ("zip", "piz")})
    denoise: str = field(default="layer", metadata={
        "doc": "Open Image Denoise: 'layer' adds denoised.R/G/B beside the beauty, 'replace' replaces it, 'off'",
        "choices": ("off", "layer", "replace")})
    shutter: float = field(default=0.0, metadata={"doc": "motion blur: shutter open, fraction of a frame", "range": (0.0, 1.0)})
    subframes: int = field(default=4, metadata={"doc": "sub-frames averaged for motion blur", "range": (1, 256)})
    texture_size: int = field(default=0, metadata={"doc": "texture morph: width of each keyframe's texture in the "
                                                          "lattice's layout (height = width / 2); 0 = vertex colours",
                                                   "range": (0, 8192)})
    lod: int = field(default=1, metadata={"doc": "level of detail: every lod-th ring and point of the fitted "
                                                 "lattices (1 = all; also for morph animate)", "range": (1, 64)})
    dissolve: int = field(default=0, metadata={"doc": "frames on each side of a keyframe's hold that cross-fade "
                                                      "between the original and the approximation (0 = a cut)",
                                               "range": (0, 1000)})

    def validate(self, where: str) -> None:
        if self.shutter > 0 and self.subframes > self.spp:
            raise MorphInputError(f"{where}.subframes: {self.subframes} sub-frames need at least as many samples per "
                                  f"pixel, spp is {self.spp}")


@dataclass(frozen=True)
class CameraKey:
    frame: float = field(metadata={"doc": "frame number (fractions allowed)"})
    eye: Vec3 | None = field(default=None, metadata={"doc": "camera position"})
    target: Vec3 | None = field(default=None, metadata={"doc": "point looked at"})
    fov: float | None = field(default=None, metadata={"doc": "horizontal field of view, degrees", "range": (0.01, 170.0)})


@dataclass(frozen=True)
class CameraSpec:
    model: str = field(default="perspective", metadata={"doc": "camera model", "choices": ("perspective", "thinlens")})
    eye: Vec3 = field(default=(0.0, 0.25, 1.5), metadata={"doc": "camera position"})
    target: Vec3 = field(default=(0.0, -0.02, 0.0), metadata={"doc": "point looked at"})
    up: Vec3 = field(default=(0.0, 1.0, 0.0), metadata={"doc": "up direction"})
    fov: float = field(default=38.0, metadata={"doc": "horizontal field of view, degrees", "range": (0.01, 170.0)})
    aperture_radius: float = field(default=0.02, metadata={"doc": "thinlens lens radius", "range": (0.0, 10.0)})
    focus_distance: float = field(default=0.0, metadata={"doc": "thinlens focus distance, 0 = eye to target",
                                                         "range": (0.0, 1e6)})
    orbit: float = field(default=0.0, metadata={"doc": "turntable degrees over the sequence", "range": (-36000.0, 36000.0)})
    key: list[CameraKey] = field(default_factory=tuple, metadata={"doc": "animation keys"})

    def validate(self, where: str) -> None:
        if np.linalg.norm(np.subtract(self.eye, self.target)) < 1e-6:
            raise MorphInputError(f"{where}: eye and target are the same point")
        if np.linalg.norm(np.cross(np.subtract(self.target, self.eye), self.up)) < 1e-9:
            raise MorphInputError(f"{where}.up: {list(self.up)} is parallel to the viewing direction")
        frames = [k.frame for k in self.key]
        if frames != sorted(frames) or len(set(frames)) != len(frames):
            raise MorphInputError(f"{where}.key: frames must increase, got {frames}")


@dataclass(frozen=True)
class LightSpec:
    type: str = field(metadata={"doc": "light kind", "choices": LIGHTS})
    color: Vec3 = field(default=(1.0, 1.0, 1.0), metadata={"doc": "linear RGB", "range": (0.0, None)})
    intensity: float = field(default=1.0, metadata={"doc": "multiplier", "range": (0.0, 1e6)})
    sun_elevation: float | None = field(default=None, metadata={"doc": "sunsky", "range": (-90.0, 90.0)})
    sun_azimuth: float | None = field(default=None, metadata={"doc": "sunsky", "range": (-360.0, 360.0)})
    turbidity: float | None = field(default=None, metadata={"doc": "sunsky", "range": (1.0, 10.0)})
    file: str | None = field(default=None, metadata={"doc": "envmap image"})
    yaw: float | None = field(default=None, metadata={"doc": "envmap rotation", "range": (-360.0, 360.0)})
    position: Vec3 | None = field(default=None, metadata={"doc": "area light centre"})
    target: Vec3 | None = field(default=None, metadata={"doc": "area light aim"})
    size: float | None = field(default=None, metadata={"doc": "area light edge", "range": (1e-4, 1e4)})

    KEYS = {"sunsky": ("sun_elevation", "sun_azimuth", "turbidity"), "envmap": ("file", "yaw"),
            "area": ("position", "target", "size"), "constant": ()}

    def validate(self, where: str) -> None:
        for name in sum(self.KEYS.values(), ()):
            if getattr(self, name) is not None and name not in self.KEYS[self.type]:
                raise MorphInputError(f"{where}.{name}: not a setting of a {self.type!r} light "
                                      f"(it takes: {', '.join(self.KEYS[self.type] + ('color', 'intensity')) })")
        if self.type == "envmap" and self.file is None:
            raise MorphInputError(f"{where}.file: an 'envmap' light needs an image file (EXR or HDR)")
        if self.type == "envmap" and not self.file.lower().endswith((".exr", ".hdr")):
            raise MorphInputError(f"{where}.file: {self.file}: environment maps must be .exr or .hdr")
        if self.type == "area" and self.position is None:
            raise MorphInputError(f"{where}.position: an 'area' light needs a position")

    def sun_direction(self) -> np.ndarray:
        el = math.radians(40.0 if self.sun_elevation is None else self.sun_elevation)
        az = math.radians(30.0 if self.sun_azimuth is None else self.sun_azimuth)
        return np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])


@dataclass(frozen=True)
class GroundSpec:
    enabled: bool = field(default=True, metadata={"doc": "a ground plane under the models"})
    color: Vec3 = field(default=(0.5, 0.5, 0.5), metadata={"doc": "linear albedo", "range": (0.0, 1.0)})


@dataclass(frozen=True)
class MaterialSpec:
    preset: str = field(default="satin", metadata={"doc": "parameter preset", "choices": tuple(MATERIALS)})
    roughness: float | None = field(default=None, metadata={"doc": "principled roughness", "range": (0.0, 1.0)})
    metallic: float | None = field(default=None, metadata={"doc": "principled metallic", "range": (0.0, 1.0)})
    specular: float | None = field(default=None, metadata={"doc": "principled specular", "range": (0.0, 1.0)})

    def params(self) -> dict:
        out = dict(MATERIALS[self.preset])
        out.update({k: getattr(self, k) for k in out if getattr(self, k) is not None})
        return out


def apply_quality(render_table, where: str) -> dict:
    """``[render]`` with the quality preset's defaults filled in under the keys given."""
    if not isinstance(render_table, dict):
        raise MorphInputError(f"{where}: expected a table, got {render_table!r}")
    q = render_table.get("quality", "preview")
    if q not in QUALITY:
        raise MorphInputError(f"{where}.quality: {q!r} is not one of {', '.join(map(repr, QUALITY))}")
    return {**QUALITY[q], **render_table}


@dataclass(frozen=True)
class CameraState:
    eye: np.ndarray
    target: np.ndarray
    up: np.ndarray
    fov: float
    focus_distance: float


def camera_at(cam: CameraSpec, frame: float, frame_count: int, start: int = 1) -> CameraState:
    """The camera at (fractional) ``frame``: keys interpolated linearly (held before the first and after
    the last), then the turntable orbit, ``orbit`` degrees over the ``frame_count`` frames from ``start``
    (so a 360 orbit loops: frame ``start + frame_count`` would equal frame ``start``)."""
    eye, target, fov = np.array(cam.eye, float), np.array(cam.target, float), float(cam.fov)
    tracks = {"eye": [], "target": [], "fov": []}
    for k in cam.key:
        for name in tracks:
            if getattr(k, name) is not None:
                tracks[name].append((k.frame, getattr(k, name)))
    values = {"eye": eye, "target": target, "fov": fov}
    for name, keys in tracks.items():
        if keys:
            t = np.array([f for f, _ in keys])
            v = np.array([np.atleast_1d(x) for _, x in keys], dtype=float)
            values[name] = np.array([np.interp(frame, t, v[:, j]) for j in range(v.shape[1])])
    eye, target, fov = values["eye"], values["target"], float(np.atleast_1d(values["fov"])[0])
    up = np.array(cam.up, float) / np.linalg.norm(cam.up)
    if cam.orbit:
        angle = math.radians(cam.orbit) * (frame - start) / max(frame_count, 1)
        eye = target + _rotate(eye - target, up, angle)
    focus = cam.focus_distance or float(np.linalg.norm(target - eye))
    return CameraState(eye, target, up, fov, focus)


def _rotate(v, axis, angle):
    """Rodrigues' rotation of ``v`` about unit ``axis``."""
    c, s = math.cos(angle), math.sin(angle)
    return v * c + np.cross(axis, v) * s + axis * np.dot(axis, v) * (1 - c)
