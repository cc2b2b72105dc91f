"""Previews of a rendered sequence: an H.264 movie and a contact sheet, through a display transform.

Display transforms (``--display``), applied to previews only; EXRs are never display-referred:

* ``srgb`` (default): the linear Rec.709 image is clipped to [0, 1] and encoded with the sRGB transfer
  curve (IEC 61966-2-1), 8 bits;
* ``aces``: OpenColorIO's built-in studio config (``ocio://studio-config-latest``, ACES 2 in
  OpenColorIO 2.6): from ``Linear Rec.709 (sRGB)`` to the ``sRGB - Display`` display through the
  ``ACES 2.0 - SDR 100 nits (Rec.709)`` view (a filmic tone scale: highlights roll off instead of clipping).

The picture shown is the denoised layer (``denoised.R/G/B``) when the frame has one, else the beauty. The movie is H.264, yuv420p, tagged BT.709 (primaries, transfer
and matrix), made with the FFmpeg binary that ships in the ``imageio-ffmpeg`` wheel.
"""

from __future__ import annotations

import glob
import re
import subprocess
from functools import lru_cache
from pathlib import Path

import numpy as np

from morph.atomic import atomic_write, check_writable
from morph.color import linear_to_srgb8
from morph.errors import MorphInputError


def sequence_files(pattern: str) -> list[Path]:
    """The existing frames of ``name.####.exr``, in frame order."""
    if not re.search(r"#+", pattern):
        raise MorphInputError(f"{pattern}: the frame pattern needs a run of '#', e.g. out/name.####.exr")
    files = sorted(glob.glob(re.sub(r"#+", lambda m: "[0-9]" * len(m.group(0)), pattern, count=1)))
    if not files:
        raise MorphInputError(f"{pattern}: no frames match")
    return [Path(f) for f in files]


DISPLAYS = ("srgb", "aces")
OCIO_CONFIG = "ocio://studio-config-latest"
OCIO_SOURCE, OCIO_DISPLAY, OCIO_VIEW = "Linear Rec.709 (sRGB)", "sRGB - Display", "ACES 2.0 - SDR 100 nits (Rec.709)"


@lru_cache(maxsize=1)
def _aces_processor():
    import PyOpenColorIO as ocio

    config = ocio.Config.CreateFromFile(OCIO_CONFIG)
    t = ocio.DisplayViewTransform(src=OCIO_SOURCE, display=OCIO_DISPLAY, view=OCIO_VIEW)
    return config.getProcessor(t).getDefaultCPUProcessor()


def display_transform(rgb: np.ndarray, display: str = "srgb") -> np.ndarray:
    """Linear Rec.709 ``(h, w, 3)`` -> 8-bit display values through the named transform."""
    rgb = np.nan_to_num(np.asarray(rgb, dtype=np.float32))
    if display == "srgb":
        return linear_to_srgb8(rgb)
    if display != "aces":
        raise MorphInputError(f"--display: {display!r} is not one of {', '.join(DISPLAYS)}")
    out = np.ascontiguousarray(np.maximum(rgb, 0.0))
    _aces_processor().applyRGB(out)
    return (np.clip(out, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def display_frames(files: list[Path], display: str = "srgb") -> list[np.ndarray]:
    import OpenEXR

    out = []
    for f in files:
        try:
            with OpenEXR.File(str(f), separate_channels=True) as exr:
                ch = exr.channels()
                names = ("denoised.R", "denoised.G", "denoised.B") if "denoised.R" in ch else ("R", "G", "B")
                rgb = np.stack([ch[n].pixels for n in names], axis=-1).astype(np.float32)
        except Exception as exc:  # a damaged file: name it
            raise MorphInputError(f"{f}: not a readable OpenEXR beauty frame ({exc})") from exc
        out.append(display_transform(rgb, display))
    return out


def write_movie(path: Path, frames: list[np.ndarray], fps: float) -> None:
    import imageio_ffmpeg

    h, w = frames[0].shape[:2]
    h2, w2 = h + h % 2, w + w % 2                      # yuv420p needs even sizes
    tags = "setparams=color_primaries=bt709:color_trc=bt709:colorspace=bt709"

    def write(tmp):
        cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
               "-s", f"{w2}x{h2}", "-r", f"{fps:g}", "-i", "-",
               "-vf", f"{tags},scale=out_color_matrix=bt709:out_range=tv",
               "-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", "18",
               "-color_primaries", "bt709", "-color_trc", "bt709", "-colorspace", "bt709", "-f", "mp4", str(tmp)]
        data = b"".join(np.pad(f, ((0, h2 - h), (0, w2 - w), (0, 0)), mode="edge").tobytes() for f in frames)
        r = subprocess.run(cmd, input=data, capture_output=True)
        if r.returncode != 0:
            raise RuntimeError(f"ffmpeg failed: {r.stderr.decode(errors='replace').strip()}")

    atomic_write(path, write)


def preview(pattern: str, movie: str | Path, sheet: str | Path | None = None, fps: float = 24.0,
            display: str = "srgb") -> dict:
    from PIL import Image

    from .sequence import contact_sheet

    movie = check_writable(movie, "movie")
    if movie.suffix.lower() != ".mp4":
        raise MorphInputError(f"-o {movie}: the movie is written as H.264 in an .mp4 file")
    if sheet is not None:
        sheet = check_writable(sheet, "contact sheet")
    if display not in DISPLAYS:
        raise MorphInputError(f"--display: {display!r} is not one of {', '.join(DISPLAYS)}")
    frames = display_frames(sequence_files(pattern), display)
    write_movie(movie, frames, fps)
    if sheet is not None:
        atomic_write(sheet, lambda tmp: Image.fromarray(contact_sheet(frames)).save(tmp, format="PNG"))
    return {"frames": len(frames), "movie": str(movie), "sheet": None if sheet is None else str(sheet)}
