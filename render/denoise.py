"""Denoising with Intel Open Image Denoise (``pyoidn``), guided by the albedo and normal passes.

The beauty stays untouched: the denoised image is an extra layer (``denoised.R/G/B``) unless the scene
asks to replace the beauty (``[render] denoise = "replace"``). HDR mode (the beauty is linear light).
"""

from __future__ import annotations

import numpy as np

from morph.errors import MorphBackendError

MODES = ("off", "layer", "replace")


def denoise(rgb: np.ndarray, albedo: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Denoised linear RGB ``(h, w, 3)`` float32 from the noisy beauty and its guides."""
    import pyoidn

    color = np.ascontiguousarray(np.nan_to_num(rgb), dtype=np.float32)
    alb = np.ascontiguousarray(np.clip(np.nan_to_num(albedo), 0, 1), dtype=np.float32)
    nrm = np.ascontiguousarray(np.nan_to_num(normal), dtype=np.float32)
    out = np.zeros_like(color)
    device = pyoidn.Device()
    device.commit()
    flt = pyoidn.Filter(device, "RT")
    try:
        for name, img in ((pyoidn.OIDN_IMAGE_COLOR, color), (pyoidn.OIDN_IMAGE_ALBEDO, alb),
                          (pyoidn.OIDN_IMAGE_NORMAL, nrm), (pyoidn.OIDN_IMAGE_OUTPUT, out)):
            flt.set_image(name, img, pyoidn.OIDN_FORMAT_FLOAT3)
        flt.set_bool("hdr", True)
        flt.commit()
        flt.execute()
        err = device.get_error()
        if err:
            raise MorphBackendError(f"Open Image Denoise failed: {err}")
    finally:
        flt.release()
        device.release()
    return out
