"""Frame specs, as farms pass them (``--frames``, or ``--start/--end/--step``).

Parsed with ``fileseq`` (the frame-range library of the VFX pipeline world); one meaning per symbol:

=====================  =====================================================================
``1001``               one frame
``1-100``              a range, inclusive
``1-100x5``            every 5th frame: 1, 6, 11, ... (``x`` is fileseq's step)
``1-5:2``              **step** as in Open Job Description and Deadline: 1, 3, 5. ``:`` always means
                       step here, never fileseq's "staggered" order; OpenJD chunk expressions such
                       as ``10-15:2,1-5`` are taken verbatim
``1-3,7,10-20``        lists of any of these
``-5--1``, ``-3-3``    negative frames (with ``[timeline] start`` below 1)
``10-1``, ``10-1x2``   reverse ranges: rendered in that order
=====================  =====================================================================

Rejected with one line: empty parts, a term with both ``x`` and ``:``, fileseq's other modifiers
(``y`` inverted steps, padding characters ``#@``), a zero or negative step, and any frame outside the
scene's timeline. A frame listed twice is rendered once, at its first place.
"""

from __future__ import annotations

import re

from .errors import MorphInputError

_TERM = re.compile(r"(-?\d+)(?:-(-?\d+)(?:([x:])(-?\d+))?)?")


def parse_frame_spec(spec: str, where: str = "--frames") -> list[int]:
    """The frames of ``spec`` in order, without repeats."""
    import fileseq

    text = str(spec).strip()
    if not text:
        raise MorphInputError(f"{where}: empty frame spec")
    terms = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            raise MorphInputError(f"{where} {spec}: an empty item between commas")
        m = _TERM.fullmatch(part)
        if not m:
            hint = " ('x' and ':' both mean step; use one)" if "x" in part and ":" in part else ""
            raise MorphInputError(f"{where} {spec}: {part!r} is not a frame, A-B, A-BxN or A-B:N{hint}")
        if m.group(3) is not None and int(m.group(4)) <= 0:
            raise MorphInputError(f"{where} {spec}: {part!r}: the step must be a positive integer")
        terms.append(part.replace(":", "x"))          # ':' is OpenJD's step: fileseq's is 'x'
    try:
        frames = list(fileseq.FrameSet(",".join(terms)))
    except fileseq.ParseException as exc:  # pragma: no cover - the pattern above admits only valid terms
        raise MorphInputError(f"{where} {spec}: {exc}") from None
    return list(dict.fromkeys(int(f) for f in frames))


def select_frames(timeline, spec: str | None = None, start: int | None = None, end: int | None = None,
                  step: int | None = None) -> list[int]:
    """Frames to render: ``spec``, or ``--start/--end/--step`` (each defaulting to the timeline's first
    frame, last frame and 1), or the whole timeline; all inside the timeline."""
    if spec is not None and (start, end, step) != (None, None, None):
        raise MorphInputError("--frames cannot be combined with --start/--end/--step: give one or the other")
    if spec is not None:
        frames, where = parse_frame_spec(spec), f"--frames {spec}"
    else:
        a = timeline.start if start is None else start
        b = timeline.last if end is None else end
        s = 1 if step is None else step
        if s <= 0:
            raise MorphInputError(f"--step: {s} must be a positive integer")
        if b < a:
            raise MorphInputError(f"--start {a} --end {b}: the end comes before the start")
        frames, where = list(range(a, b + 1, s)), f"--start {a} --end {b}"
    for f in frames:
        if not timeline.start <= f <= timeline.last:
            raise MorphInputError(f"{where}: frame {f} is outside the timeline ({timeline.start}-{timeline.last})")
    return frames
