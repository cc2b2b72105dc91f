"""Timing of a morph sequence: frames per segment, holds, easing curves.

Frame numbers start at ``start`` (1 unless the scene says otherwise, e.g. 1001 as in film). A sequence of ``K`` keyframes has ``K - 1`` segments; keyframe ``k`` is held
for ``hold`` frames (the first frame of the hold is the keyframe itself), then segment ``k`` plays its
``frames_per_segment`` in-between frames with eased time ``u`` in (0, 1). The last keyframe closes the
sequence with its own hold. Morph time ``k + u`` runs from 0 (first keyframe) to ``K - 1`` (last).

Easing curves map linear segment time ``t`` in [0, 1] to ``u`` in [0, 1] with ``u(0) = 0``, ``u(1) = 1``:
``linear``; ``smoothstep`` (3t^2 - 2t^3, zero slope at both ends); ``ease_in`` (t^3), ``ease_out``
(1 - (1 - t)^3), ``ease_in_out`` (cubic, zero slope at both ends); ``cubic_bezier`` with control points
``(x1, y1, x2, y2)`` as in CSS (x solved for t by bisection, then y).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import MorphInputError

EASINGS = ("linear", "smoothstep", "ease_in", "ease_out", "ease_in_out", "cubic_bezier")


def _bezier(p1: float, p2: float, s):
    """One coordinate of a cubic Bezier from 0 to 1 with inner control values ``p1``, ``p2``."""
    return 3 * (1 - s) ** 2 * s * p1 + 3 * (1 - s) * s ** 2 * p2 + s ** 3


def ease(name: str, t, control=(0.25, 0.1, 0.25, 1.0)):
    """Eased time for linear time ``t`` (scalar or array) in [0, 1]."""
    t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
    if name == "linear":
        return t
    if name == "smoothstep":
        return t * t * (3 - 2 * t)
    if name == "ease_in":
        return t ** 3
    if name == "ease_out":
        return 1 - (1 - t) ** 3
    if name == "ease_in_out":
        return np.where(t < 0.5, 4 * t ** 3, 1 - (-2 * t + 2) ** 3 / 2)
    if name == "cubic_bezier":
        x1, y1, x2, y2 = control
        lo, hi = np.zeros_like(t), np.ones_like(t)
        for _ in range(60):  # x(s) is monotone for x1, x2 in [0, 1]: bisection to float precision
            mid = 0.5 * (lo + hi)
            below = _bezier(x1, x2, mid) < t
            lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
        return _bezier(y1, y2, 0.5 * (lo + hi))
    raise MorphInputError(f"easing: {name!r} is not one of {', '.join(EASINGS)}")


@dataclass(frozen=True)
class FrameTime:
    """Where a frame falls: ``segment`` (keyframe index it leaves), eased ``u``, and ``keyframe`` (the
    keyframe index when the frame shows a keyframe exactly, else None)."""

    frame: int
    segment: int
    u: float
    keyframe: int | None

    @property
    def morph_time(self) -> float:
        return self.segment + self.u


@dataclass(frozen=True)
class Timeline:
    keyframes: int
    frames_per_segment: int = 12
    hold: int = 1
    easing: str = "smoothstep"
    bezier: tuple = (0.25, 0.1, 0.25, 1.0)
    start: int = 1

    @property
    def frame_count(self) -> int:
        return self.keyframes * self.hold + (self.keyframes - 1) * (self.frames_per_segment - 1)

    @property
    def last(self) -> int:
        return self.start + self.frame_count - 1

    @property
    def frames(self) -> range:
        return range(self.start, self.last + 1)

    def at(self, frame: int) -> FrameTime:
        """The morph time of ``frame`` (``start`` .. ``last``)."""
        if not self.start <= frame <= self.last:
            raise MorphInputError(f"frame {frame} is outside the timeline ({self.start}-{self.last})")
        i = frame - self.start
        block = self.hold + self.frames_per_segment - 1        # one keyframe's hold + its segment's in-betweens
        k, j = divmod(i, block)
        if k >= self.keyframes - 1:                             # the last keyframe's hold
            return FrameTime(frame, self.keyframes - 2, 1.0, self.keyframes - 1) if self.keyframes > 1 else \
                FrameTime(frame, 0, 0.0, 0)
        if j < self.hold:
            return FrameTime(frame, k, 0.0, k)
        t = (j - self.hold + 1) / self.frames_per_segment
        return FrameTime(frame, k, float(ease(self.easing, t, self.bezier)), None)
