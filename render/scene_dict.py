"""Scene construction as pure functions returning the dict given to ``mi.load_dict`` once.

Transforms are left as plain 4x4 matrices (``("matrix", m)``) or ``("look_at", eye, target, up)`` tuples;
:mod:`render.mitsuba_scene` turns them into Mitsuba transforms. The settings come from the scene file's
render tables (:mod:`morph.render_settings`).
"""

from __future__ import annotations

import numpy as np

from morph.render_settings import CameraSpec, CameraState, GroundSpec, LightSpec, MaterialSpec

#: AOVs rendered beside the beauty, in this channel order after R, G, B, A
AOVS = "albedo:albedo,nn:sh_normal,pos:position"

#: the studio used when a scene file names no lights: a soft sky and a key area light
DEFAULT_LIGHTS = (LightSpec(type="constant", color=(0.35, 0.38, 0.42)),
                  LightSpec(type="area", position=(-1.5, 2.5, 2.0), target=(0.0, 0.0, 0.0), size=1.2,
                            color=(1.0, 0.967, 0.917), intensity=6.0))


#: Mitsuba's sunsky frame (zenith +Z) to ours (+Y up)
Z_UP_TO_Y_UP = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]])


def look_at_camera(eye, target, up=(0.0, 1.0, 0.0), fov=35.0, width=320, height=240, spp=16, seed=0,
                   model="perspective", aperture_radius=0.02, focus_distance=None) -> dict:
    cam = {"type": model, "fov": float(fov), "near_clip": 0.01, "far_clip": 1000.0,
           "to_world": ("look_at", tuple(map(float, eye)), tuple(map(float, target)), tuple(map(float, up))),
           "sampler": {"type": "independent", "sample_count": int(spp), "seed": int(seed)},
           "film": {"type": "hdrfilm", "width": int(width), "height": int(height), "pixel_format": "rgba",
                    # a box filter makes renders bit-identical across runs and thread counts
                    "rfilter": {"type": "box"}}}
    if model == "thinlens":
        cam["aperture_radius"] = float(aperture_radius)
        cam["focus_distance"] = float(focus_distance if focus_distance else np.linalg.norm(np.subtract(target, eye)))
    return cam


def scene_camera(spec: CameraSpec, state: CameraState, width: int, height: int, spp: int) -> dict:
    return look_at_camera(state.eye, state.target, state.up, state.fov, width, height, spp, model=spec.model,
                          aperture_radius=spec.aperture_radius, focus_distance=state.focus_distance)


def light_dicts(lights=DEFAULT_LIGHTS) -> dict:
    """``light0``, ``light1``, ... as Mitsuba emitters (the envmap file is read by Mitsuba at load)."""
    out = {}
    for i, light in enumerate(lights or DEFAULT_LIGHTS):
        rgb = {"type": "rgb", "value": [float(c) * light.intensity for c in light.color]}
        if light.type == "constant":
            d = {"type": "constant", "radiance": rgb}
        elif light.type == "sunsky":
            # Mitsuba's sky is z-up in its own frame: turned so its zenith is our +Y (the sun direction is
            # given in world space)
            d = {"type": "sunsky", "sun_direction": light.sun_direction().tolist(), "to_world": ("matrix", Z_UP_TO_Y_UP),
                 "turbidity": 3.0 if light.turbidity is None else light.turbidity,
                 "sun_scale": light.intensity, "sky_scale": light.intensity}
        elif light.type == "envmap":
            d = {"type": "envmap", "filename": light.file, "scale": light.intensity,
                 "to_world": ("matrix", yaw_matrix(light.yaw or 0.0))}
        else:
            size = 1.2 if light.size is None else light.size
            d = {"type": "rectangle", "to_world": ("matrix", area_light_matrix(light.position, light.target or (0, 0, 0), size)),
                 "emitter": {"type": "area", "radiance": rgb}}
        out[f"light{i}"] = d
    return out


def principled(base_color: dict, material: MaterialSpec) -> dict:
    return {"type": "principled", **{k: float(v) for k, v in material.params().items()}, "base_color": base_color}


def morph_scene(camera: dict, ground_y: float, lights=DEFAULT_LIGHTS, ground: GroundSpec = GroundSpec(),
                max_depth: int = 6) -> dict:
    """A studio: the lights, a ground plane; the morphing mesh and the originals are added by the caller
    (they are built in memory)."""
    d = {
        "type": "scene",
        # the beauty (a path tracer) and, in the same pass, the compositing AOVs (render/passes.py)
        "integrator": {"type": "aov", "aovs": AOVS, "integrator": {"type": "path", "max_depth": int(max_depth)}},
        "sensor": camera,
        **light_dicts(lights),
    }
    if ground.enabled:
        d["ground"] = {"type": "rectangle", "to_world": ("matrix", ground_matrix(ground_y)),
                       "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": list(map(float, ground.color))}}}
    return d


def ground_matrix(y: float, size: float = 20.0) -> np.ndarray:
    """The ground rectangle (Mitsuba's rectangle spans [-1, 1]^2 in z = 0, facing +z) laid at height y."""
    m = np.array([[size, 0, 0, 0], [0, 0, size, y], [0, -size, 0, 0], [0, 0, 0, 1]], dtype=np.float64)
    return m


def yaw_matrix(degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    m = np.eye(4)
    m[0, 0], m[0, 2], m[2, 0], m[2, 2] = np.cos(a), np.sin(a), -np.sin(a), np.cos(a)
    return m


def area_light_matrix(position=(-1.5, 2.5, 2.0), target=(0.0, 0.0, 0.0), size: float = 1.2) -> np.ndarray:
    """A ``size`` x ``size`` square light at ``position`` facing ``target``."""
    eye = np.asarray(position, float)
    z = np.asarray(target, float) - eye          # the rectangle emits along its +z
    z /= np.linalg.norm(z)
    up = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.99 else np.array([1.0, 0.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = 0.5 * size * x, 0.5 * size * y, z, eye
    return m
