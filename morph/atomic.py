"""Atomic output: write to a hidden temporary file in the target folder, flush, then rename into
place, so a reader (or a crash) never sees a half-written file.

Temporary files are named ``.NAME.HOST.PID.RANDOM.tmp`` in the target's folder (the same filesystem, so
the rename is atomic). A process killed with ``kill -9`` leaves its temporary file behind;
:func:`clean_stale_temporaries` removes those at the next start: files of a process on this host that
is no longer running, and files of other hosts untouched for :data:`STALE_SECONDS` (a live writer
finishes a file in seconds), so nodes sharing a folder never delete each other's work in progress.
"""

from __future__ import annotations

import os
import re
import socket
import tempfile
import time
from pathlib import Path

STALE_SECONDS = 15 * 60
_UMASK = os.umask(0)
os.umask(_UMASK)
_TEMP = re.compile(r"^\.(?P<name>.+)\.(?P<host>[A-Za-z0-9_-]+)\.(?P<pid>\d+)\.[^.]+\.tmp$")


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9_-]", "-", socket.gethostname().split(".")[0]) or "host"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale_temporaries(folder: str | Path, name_matches=lambda name: True) -> list[Path]:
    """Remove leftover temporary files of :func:`atomic_write` in ``folder`` whose target name passes
    ``name_matches``; returns what was removed."""
    folder = Path(folder)
    removed = []
    if not folder.is_dir():
        return removed
    host, now = _host(), time.time()
    for p in folder.iterdir():
        m = _TEMP.match(p.name)
        if not m or not name_matches(m.group("name")):
            continue
        try:
            stale = (m.group("host") == host and not _alive(int(m.group("pid")))) or \
                now - p.stat().st_mtime > STALE_SECONDS
            if stale:
                p.unlink()
                removed.append(p)
        except FileNotFoundError:
            pass
    return removed

from .errors import MorphInputError


def check_writable(path: str | Path, what: str = "output") -> Path:
    """Fail early (before any work) if ``path`` could not be written: its folder, or the nearest folder
    above it that exists, must be a writable folder. Nothing is created here (folders are made when
    the first file is written), so a run that stops on bad input leaves nothing behind."""
    p = Path(path)
    if p.is_dir():
        raise MorphInputError(f"{p}: is a directory, expected a file name for the {what}")
    folder = p.parent if str(p.parent) else Path(".")
    probe = folder
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise MorphInputError(f"{p}: cannot create {what} folder {folder} ({probe} is a file, not a folder)")
    if not os.access(probe, os.W_OK):
        raise MorphInputError(f"{p}: {what} folder {folder} is not writable")
    return p


def atomic_write(path: str | Path, write) -> Path:
    """Call ``write(tmp_path)`` then rename ``tmp_path`` onto ``path``; the temporary file is removed
    if ``write`` fails."""
    p = Path(path)
    if str(p.parent):
        p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.{_host()}.{os.getpid()}.", suffix=".tmp",
                               dir=p.parent if str(p.parent) else ".")
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_UMASK)          # mkstemp makes 0600; outputs get the usual permissions
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return p


def atomic_write_json(path: str | Path, value) -> Path:
    """:func:`atomic_write` of ``value`` as indented JSON text (values JSON cannot hold, such as paths,
    written as strings)."""
    import json

    return atomic_write(path, lambda tmp: Path(tmp).write_text(json.dumps(value, indent=2, default=str) + "\n"))
