"""Colour conversions at the boundary: everything inside morph is linear Rec.709 RGB in [0, 1].

8-bit colours from PLY/OFF files and base-colour textures are sRGB-encoded and converted here once;
glTF ``COLOR_0`` and ``baseColorFactor`` and OBJ ``Kd`` are linear factors by their specifications and
are only rescaled.
"""

from __future__ import annotations

import numpy as np


def srgb_to_linear(c):
    """sRGB-encoded values in [0, 1] -> linear (the IEC 61966-2-1 piecewise curve)."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c):
    """Linear values -> sRGB-encoded values in [0, 1] (clipped)."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055)


#: 8-bit sRGB code value -> linear float, for textures kept as uint8 to save memory.
SRGB8_TO_LINEAR = srgb_to_linear(np.arange(256) / 255.0).astype(np.float32)


def linear_to_srgb8(c) -> np.ndarray:
    """Linear values -> 8-bit sRGB code values (for exported vertex colours and previews)."""
    return np.round(linear_to_srgb(c) * 255.0).astype(np.uint8)
