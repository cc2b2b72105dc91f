"""Atomic output: write to a hidden temporary file in the target folder, flush, then rename into
place, so a reader (or a crash) never sees a half-written file."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from .errors import MorphInputError


def check_writable(path: str | Path, what: str = "output") -> Path:
    """Fail early (before any work) if ``path``'s folder cannot be written."""
    p = Path(path)
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.exists():
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise MorphInputError(f"{p}: cannot create {what} folder {folder} ({exc.strerror})") from exc
    if not folder.is_dir() or not os.access(folder, os.W_OK):
        raise MorphInputError(f"{p}: {what} folder {folder} is not writable")
    if p.is_dir():
        raise MorphInputError(f"{p}: is a directory, expected a file name for the {what}")
    return p


def atomic_write(path: str | Path, write) -> Path:
    """Call ``write(tmp_path)`` then rename ``tmp_path`` onto ``path``; the temporary file is removed
    if ``write`` fails."""
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent if str(p.parent) else ".")
    os.close(fd)
    try:
        write(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return p
