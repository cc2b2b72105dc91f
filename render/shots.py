"""What each frame of a sequence shows: the morph state and the camera at the frame, or at each
sub-frame of the shutter for motion blur; and the checks that a shot can be rendered at all.

Motion blur (Mitsuba 3.9 has none built in): ``[render] shutter`` is the open shutter as a fraction of
the frame interval, centred on the frame; ``subframes`` evenly spaced times in it are rendered with the
frame's samples split between them and distinct seeds, and averaged (:meth:`MorphRenderer.render_frame`).
Between two frames the lattice moves linearly (as with per-frame vertex motion in other renderers);
the camera follows its own keys and orbit at the exact sub-frame time. A frame that shows an original
model (keyframes, holds) keeps it still through the shutter; only the camera moves.

Swaps: a keyframe's hold shows its original model (paper section 2); with ``[render] dissolve = N``
the N frames on each side cross-fade between the original and the approximation instead of cutting
(:func:`dissolve_weight`): both are rendered with the frame's seed and mixed.
"""

from __future__ import annotations

import math

import numpy as np

from morph.animate import FittedScene, frame_state, texture_state
from morph.errors import MorphInputError
from morph.render_settings import camera_at
from morph.winding import winding_number

from .mitsuba_scene import ShownState


def subframe_times(frame: int, shutter: float, subframes: int) -> list[float]:
    if shutter <= 0 or subframes <= 1:
        return [float(frame)]
    return [frame + shutter * ((k + 0.5) / subframes - 0.5) for k in range(subframes)]


def _lattice_at(fs: FittedScene, t: float, known: dict):
    """Lattice positions, normals, colours at fractional frame ``t`` (linear between frames); ``known``
    keeps the whole frames' states, so a frame's sub-frames interpolate each neighbour once."""
    def whole(f):
        if f not in known:
            known[f] = frame_state(fs, f)[:3]
        return known[f]

    tl = fs.scene.timeline
    t = min(max(t, float(tl.start)), float(tl.last))
    f0 = int(math.floor(t))
    a = t - f0
    p0, c0, n0 = whole(f0)
    if a == 0.0 or f0 >= tl.last:
        return p0, n0, c0
    p1, c1, n1 = whole(f0 + 1)
    nor = (1 - a) * n0 + a * n1
    nor /= np.maximum(np.linalg.norm(nor, axis=1, keepdims=True), 1e-12)
    return (1 - a) * p0 + a * p1, nor, (1 - a) * c0 + a * c1


def centre_state(fs: FittedScene, frame: int):
    pos, col, nor, ft = frame_state(fs, frame)
    tl = fs.scene.timeline
    return ShownState(pos, nor, col, ft.keyframe, camera_at(fs.scene.camera, frame, tl.frame_count, tl.start),
                      texture_state(fs, frame)), ft


def frame_states(fs: FittedScene, frame: int):
    """``(states, centre, frame_time)``: the sub-frame states to render and the state at the shutter's
    centre (for ids and depth)."""
    scene = fs.scene
    tl = scene.timeline
    centre, ft = centre_state(fs, frame)
    pos, nor, col = centre.positions, centre.normals, centre.colors
    times = subframe_times(frame, scene.render.shutter, scene.render.subframes)
    if len(times) == 1:
        return [centre], centre, ft
    states, known = [], {frame: (pos, col, nor)}
    for t in times:
        cam = camera_at(scene.camera, t, tl.frame_count, tl.start)
        if ft.keyframe is not None:
            states.append(ShownState(pos, nor, col, ft.keyframe, cam))
        else:
            p, nn, c = _lattice_at(fs, t, known)
            states.append(ShownState(p, nn, c, None, cam, centre.texture))
    return states, centre, ft


def check_camera_outside(fs: FittedScene, frames: list[int], originals) -> None:
    """One clear error (before any frame is written) if the camera is inside the shown model at any
    requested frame (at the shutter's centre): the winding number of the eye about the lattice, or about
    the original model on frames that show one, is above one half."""
    for f in frames:
        s, _ = centre_state(fs, f)
        if s.original is not None:
            o = originals[s.original]
            w = abs(winding_number(s.camera.eye, o.vertices, o.faces))
        else:
            w = abs(winding_number(s.camera.eye, s.positions, fs.faces))
        if w > 0.5:
            shown = f"keyframe {s.original} ({fs.scene.meshes[s.original].name})" if s.original is not None \
                else "the morphing model"
            raise MorphInputError(f"{fs.scene.path}: camera: at frame {f} the camera "
                                  f"{np.round(s.camera.eye, 3).tolist()} is inside {shown}")


def dissolve_weight(timeline, frame: int, frames: int):
    """``(keyframe, weight)`` of the original model in a dissolve of ``frames`` frames on each side of a
    keyframe's hold: 1 in the hold, falling linearly to 0 over the dissolve; ``(None, 0.0)`` outside."""
    if frames <= 0:
        return None, 0.0
    block = timeline.hold + timeline.frames_per_segment - 1
    best = (None, 0.0)
    for k in range(timeline.keyframes):
        h0 = timeline.start + k * block
        h1 = h0 + timeline.hold - 1
        d = h0 - frame if frame < h0 else frame - h1 if frame > h1 else 0
        w = 1.0 - d / (frames + 1)
        if w > best[1]:
            best = (k, w)
    return best if best[1] > 0 else (None, 0.0)


def blend_passes(lattice: dict, original: dict, w: float) -> dict:
    """A dissolve: the passes mixed, ``w`` of the original; ids and depth from whichever dominates."""
    out = {k: (1 - w) * lattice[k] + w * original[k] for k in ("rgba", "albedo", "normal", "position")}
    pick = original if w >= 0.5 else lattice
    out["id"], out["Z"] = pick["id"], pick["Z"]
    return out
