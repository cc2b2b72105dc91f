"""Display transforms of the previews: the sRGB curve and OpenColorIO's built-in ACES 2 view."""

import numpy as np
import pytest

from morph.errors import MorphInputError
from render.preview import display_transform


def test_srgb_and_aces_display_transforms():
    ramp = np.array([[[v, v, v] for v in (0.0, 0.02, 0.18, 0.5, 1.0, 2.0, 8.0, 32.0)]], np.float32)
    srgb = display_transform(ramp, "srgb")[0, :, 0].astype(int)
    aces = display_transform(ramp, "aces")[0, :, 0].astype(int)
    assert srgb[0] == 0 and srgb[2] == 118 and (srgb[4:] == 255).all()      # 0.18 -> 0.461 in sRGB; clips at 1
    assert (np.diff(aces) >= 0).all() and aces[0] <= 2
    # a filmic tone scale: mid grey darker than the plain curve, highlights roll off instead of clipping
    assert 70 < aces[2] < srgb[2]
    assert aces[5] < aces[6] < aces[7] and aces[4] < 250
    with pytest.raises(MorphInputError, match="--display"):
        display_transform(ramp, "rec2020")
