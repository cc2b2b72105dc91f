"""How ``morph render`` behaves as a job on a render node (``../shared/notes/farm.md``).

* **Resume**: a frame whose EXR header parses and carries this job's fingerprint (:func:`job_fingerprint`:
  the scene file, every input file, the morph, Mitsuba and Dr.Jit versions and the variant) is complete
  and skipped unless ``--overwrite``; a frame of another job version is rendered again. Frames are only
  ever renamed into place whole (:mod:`morph.atomic`); leftover temporary files of killed runs are
  removed at the start. The fitted keyframe lattices are kept in ``.morph/fits`` beside the frames
  (named by what the fit depends on), so the chunks of a job fit once between them.
* **Exit status**: 0 when every requested frame exists; 1 when a frame failed (the others are still
  rendered first); 2 for bad input; 128 + N after signal N.
* **Cancellation**: SIGTERM, SIGINT and SIGHUP set a flag that is checked between sample passes (at most
  16 spp each), between frames and between keyframe fits; the frame in progress is dropped (no partial
  file) and the command exits 128 + N.
* **Progress**, one flushed line at a time, ``--progress``: ``plain`` (stderr lines, the default),
  ``deadline`` (``Progress: NN%`` on stdout), ``openjd`` (``openjd_progress: NN`` and
  ``openjd_status: ...`` on stdout), ``alfred`` (``ALF_PROGRESS NN%``). A summary line per frame goes to
  stderr in every format.
* **Frame logs**: one JSON file per frame under ``--log-dir`` (default ``.morph/logs`` beside the frames):
  host, pid, argv, status (``done``, ``skipped``, ``failed``, ``interrupted``), timings, error and
  traceback; and ``run.HOST.PID.json`` per run with its phases (setup, fit, scene load, frame times).
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import socket
import sys
import time
from importlib import metadata
from pathlib import Path

from morph.errors import MorphError

PROGRESS_FORMATS = ("plain", "deadline", "openjd", "alfred")
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)


class Interrupted(MorphError):
    """A stop signal arrived; the command exits with 128 + the signal number."""

    def __init__(self, signum: int):
        self.signum = signum
        self.exit_code = 128 + signum
        super().__init__(f"stopped by {signal.Signals(signum).name}; no partial frame was left")


class FramesFailed(MorphError):
    exit_code = 1


class StopFlag:
    """Signal handlers that only record the signal; :meth:`check` raises :class:`Interrupted` at the
    next safe point."""

    def __init__(self):
        self.signum = None
        self._previous = {}

    def install(self) -> "StopFlag":
        for s in STOP_SIGNALS:
            self._previous[s] = signal.signal(s, self._handle)
        return self

    def uninstall(self) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)
        self._previous = {}

    def _handle(self, signum, frame):
        if self.signum is None:
            self.signum = signum

    def check(self) -> None:
        if self.signum is not None:
            raise Interrupted(self.signum)


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "unknown"


def job_fingerprint(scene_sha256: str) -> str:
    """What makes two renders of a frame the same job: inputs and the software that renders them."""
    from morph.backend import variant_name

    parts = {"scene": scene_sha256, "morph": _version("morph"), "mitsuba": _version("mitsuba"),
             "drjit": _version("drjit"), "variant": variant_name()}
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()


def frame_is_complete(path: Path, fingerprint: str) -> bool:
    """The EXR at ``path`` parses and was written by this job."""
    if not path.is_file():
        return False
    try:
        import OpenEXR

        with OpenEXR.File(str(path), header_only=True) as f:
            return f.header().get("morph:fingerprint") == fingerprint
    except Exception:
        return False


class Progress:
    """Progress lines in the farm's format: per finished frame, and at start."""

    def __init__(self, fmt: str, total: int):
        self.fmt, self.total = fmt, max(total, 1)

    def _out(self, line: str) -> None:
        print(line, file=sys.stdout, flush=True)

    def status(self, message: str) -> None:
        if self.fmt == "openjd":
            self._out(f"openjd_status: {message}")
        print(f"[render] {message}", file=sys.stderr, flush=True)

    def frame(self, done: int, summary: str) -> None:
        pct = int(100 * done / self.total)
        if self.fmt == "deadline":
            self._out(f"Progress: {pct}%")
        elif self.fmt == "openjd":
            self._out(f"openjd_progress: {pct}")
        elif self.fmt == "alfred":
            self._out(f"ALF_PROGRESS {pct}%")
        print(f"[render] {summary} ({done}/{self.total}, {pct}%)", file=sys.stderr, flush=True)


def write_frame_log(log_dir: Path, frame_file: Path, record: dict) -> None:
    from morph.atomic import atomic_write_json

    atomic_write_json(log_dir / f"{frame_file.stem}.json", {
        "frame_file": str(frame_file), "host": socket.gethostname(), "pid": os.getpid(), "argv": sys.argv,
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **record})


def write_run_log(log_dir: Path, record: dict) -> None:
    """``run.HOST.PID.json``: the phases of one ``morph render`` run (setup, fit, scene load, frames)."""
    from morph.atomic import atomic_write_json

    host = socket.gethostname().split(".")[0]
    atomic_write_json(log_dir / f"run.{host}.{os.getpid()}.json",
                      {"host": host, "pid": os.getpid(), "argv": sys.argv, **record})
