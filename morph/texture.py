"""Base-colour textures: kept as 8-bit sRGB images, sampled bilinearly in linear space.

UV convention (trimesh, glTF after trimesh's conversion, OBJ): ``u`` to the right, ``v`` **up**, so image
row 0 is ``v = 1``. Texel centres sit at ``((i + 0.5) / W, 1 - (j + 0.5) / H)``; lookups wrap (repeat).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .color import SRGB8_TO_LINEAR
from .errors import MorphInputError


@dataclass(frozen=True, eq=False)
class Texture:
    """An 8-bit sRGB RGB image ``(H, W, 3)`` and where it came from."""

    image: np.ndarray
    source: str = ""

    @property
    def shape(self):
        return self.image.shape[:2]

    def sample(self, uv: np.ndarray) -> np.ndarray:
        """Linear RGB ``(n, 3)`` at texture coordinates ``uv`` ``(n, 2)``: bilinear, repeat wrapping.

        Each of the four texels is linearised before blending, so the filter is linear in light.
        """
        h, w = self.image.shape[:2]
        uv = np.asarray(uv, dtype=np.float64)
        # continuous pixel coordinates, texel centres at integers
        x = uv[:, 0] * w - 0.5
        y = (1.0 - uv[:, 1]) * h - 0.5
        x0 = np.floor(x)
        y0 = np.floor(y)
        fx = (x - x0)[:, None]
        fy = (y - y0)[:, None]
        x0 = x0.astype(np.int64) % w
        y0 = y0.astype(np.int64) % h
        x1 = (x0 + 1) % w
        y1 = (y0 + 1) % h
        lin = SRGB8_TO_LINEAR
        c00 = lin[self.image[y0, x0]]
        c10 = lin[self.image[y0, x1]]
        c01 = lin[self.image[y1, x0]]
        c11 = lin[self.image[y1, x1]]
        top = c00 * (1 - fx) + c10 * fx
        bottom = c01 * (1 - fx) + c11 * fx
        return (top * (1 - fy) + bottom * fy).astype(np.float64)


def texture_from_pil(img, source: str = "") -> Texture:
    """A PIL image (any mode) -> :class:`Texture` (alpha dropped, palette expanded)."""
    arr = np.asarray(img.convert("RGB"), dtype=np.uint8)
    return Texture(np.ascontiguousarray(arr), source)


def load_texture(path: str | Path, what: str = "texture") -> Texture:
    """Read an image file as a base-colour texture; one clear error if it is missing or unreadable."""
    from PIL import Image, UnidentifiedImageError

    p = Path(path)
    if not p.is_file():
        raise MorphInputError(f"{p}: {what} file does not exist")
    try:
        with Image.open(p) as img:
            return texture_from_pil(img, str(p))
    except (UnidentifiedImageError, OSError) as exc:
        raise MorphInputError(f"{p}: cannot read {what} image ({exc})") from exc
