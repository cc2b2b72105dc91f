"""Compositing passes of a frame and the multi-channel OpenEXR file they go into.

Channels (all linear, scene-referred; no display transform is ever applied here):

=================  ========  =====================================================================
``R G B A``        half      beauty (path traced), alpha = coverage
``albedo.R/G/B``   half      surface albedo (first hit), for denoising and relighting
``N.X/Y/Z``        half      world-space shading normal (first hit)
``P.X/Y/Z``        float     world-space position (first hit)
``Z``              float     camera depth: distance along the camera's view axis (``inf`` = no hit)
``id``             float     exact object id of the surface under the pixel centre (one primary ray per
                             pixel, not a filtered average); the header's ``morph:ids`` names them
``denoised.R/G/B`` half      Open Image Denoise result (``[render] denoise = "layer"``; see
                             :mod:`render.denoise`)
=================  ========  =====================================================================

Header: ``chromaticities`` (Rec.709 primaries, D65), the chosen lossless compression (ZIP or PIZ) and
``morph:*`` metadata (frame, morph time, scene hash, software versions, render settings, render time).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

REC709 = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)
COMPRESSIONS = ("zip", "piz")


def split_channels(img: np.ndarray) -> dict:
    """The renderer's ``(h, w, 13)`` output -> named passes (see :data:`render.scene_dict.AOVS`)."""
    return {"rgba": img[..., 0:4], "albedo": img[..., 4:7], "normal": img[..., 7:10], "position": img[..., 10:13]}


def camera_depth(position: np.ndarray, ids: np.ndarray, eye, target) -> np.ndarray:
    """``Z`` ``(h, w)``: depth along the view axis of each pixel's first hit; ``inf`` where nothing is hit."""
    forward = np.asarray(target, dtype=np.float64) - np.asarray(eye, dtype=np.float64)
    forward /= np.linalg.norm(forward)
    z = (position.astype(np.float64) - eye) @ forward
    return np.where(ids > 0, z, np.inf).astype(np.float32)


def write_frame_exr(path: Path, passes: dict, header: dict, compression: str = "zip") -> None:
    """Write the passes of one frame atomically (hidden temporary file, then rename)."""
    import OpenEXR

    from morph.atomic import atomic_write

    half = lambda a: np.ascontiguousarray(a, dtype=np.float16)  # noqa: E731
    full = lambda a: np.ascontiguousarray(a, dtype=np.float32)  # noqa: E731
    rgba = passes["rgba"]
    channels = {"R": half(rgba[..., 0]), "G": half(rgba[..., 1]), "B": half(rgba[..., 2]), "A": half(rgba[..., 3])}
    for i, c in enumerate("RGB"):
        channels[f"albedo.{c}"] = half(passes["albedo"][..., i])
    for i, c in enumerate("XYZ"):
        channels[f"N.{c}"] = half(passes["normal"][..., i])
        channels[f"P.{c}"] = full(passes["position"][..., i])
    if "denoised" in passes:
        for i, c in enumerate("RGB"):
            channels[f"denoised.{c}"] = half(passes["denoised"][..., i])
    channels["Z"] = full(passes["Z"])
    channels["id"] = full(passes["id"])
    h = {"compression": OpenEXR.ZIP_COMPRESSION if compression == "zip" else OpenEXR.PIZ_COMPRESSION,
         "type": OpenEXR.scanlineimage, "chromaticities": REC709}
    for k, v in header.items():
        h[k] = v if isinstance(v, (int, float, str)) else json.dumps(v, sort_keys=True)
    atomic_write(path, lambda tmp: OpenEXR.File(h, channels).write(str(tmp)))
