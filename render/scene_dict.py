"""Scene construction as a pure function returning the dict given to ``mi.load_dict`` once."""

from __future__ import annotations

import numpy as np


#: AOVs rendered beside the beauty, in this channel order after R, G, B, A
AOVS = "albedo:albedo,nn:sh_normal,pos:position"


def look_at_camera(eye, target, up=(0.0, 1.0, 0.0), fov=35.0, width=320, height=240, spp=16, seed=0) -> dict:
    return {"type": "perspective", "fov": float(fov), "near_clip": 0.01, "far_clip": 1000.0,
            "to_world": ("look_at", tuple(map(float, eye)), tuple(map(float, target)), tuple(map(float, up))),
            "sampler": {"type": "independent", "sample_count": int(spp), "seed": int(seed)},
            "film": {"type": "hdrfilm", "width": int(width), "height": int(height), "pixel_format": "rgba",
                     # a box filter makes renders bit-identical across runs and thread counts
                     "rfilter": {"type": "box"}}}


def morph_scene(camera: dict, ground_y: float) -> dict:
    """A turntable-style studio: constant sky, a key area light, a ground plane; the morphing mesh is
    added by the caller (it is built in memory)."""
    return {
        "type": "scene",
        # the beauty (a path tracer) and, in the same pass, the compositing AOVs (render/passes.py)
        "integrator": {"type": "aov", "aovs": AOVS, "integrator": {"type": "path", "max_depth": 6}},
        "sensor": camera,
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.35, 0.38, 0.42]}},
        "key": {"type": "rectangle", "to_world": ("key_light",),
                "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [6.0, 5.8, 5.5]}}},
        "ground": {"type": "rectangle", "to_world": ("ground", float(ground_y)),
                   "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.5, 0.5, 0.5]}}},
    }


def ground_matrix(y: float, size: float = 20.0) -> np.ndarray:
    """The ground rectangle (Mitsuba's rectangle spans [-1, 1]^2 in z = 0, facing +z) laid at height y."""
    m = np.array([[size, 0, 0, 0], [0, 0, size, y], [0, -size, 0, 0], [0, 0, 0, 1]], dtype=np.float64)
    return m


def key_light_matrix() -> np.ndarray:
    """A 1.2 x 1.2 area light up and to the front-left, facing the origin."""
    eye = np.array([-1.5, 2.5, 2.0])
    z = -eye / np.linalg.norm(eye)          # the rectangle emits along its +z
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = 0.6 * x, 0.6 * y, z, eye
    return m
