"""Interpolating fitted lattices that share one topology (paper section 4), as pure functions: the
whole-model form. Sequences are interpolated part by part by :mod:`morph.part_morph` (a whole model
is its one part there, in its normalised frame); :class:`Keyframe` holds each keyframe's result.

Each keyframe lattice is first placed in a normalised frame (centred on its bounding-box centre,
scaled to unit diagonal): its ``world_from_part`` frame is that translation and scale. Per time step
the shapes are interpolated in the normalised frame and placed by the interpolated frame: translation
linearly, scale geometrically. Colours are interpolated in linear light; normals are interpolated and
renormalised here; sequences turn them toward the in-between lattice's own normals in mid-morph
(``[timeline] normals``, :mod:`morph.part_morph`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Keyframe:
    """A lattice in its normalised frame: ``local`` ``(n, 3)``, ``colors``, ``normals``, and the frame
    ``translation`` ``(3,)`` and uniform ``scale`` that place it in the world."""

    local: np.ndarray
    colors: np.ndarray
    normals: np.ndarray
    translation: np.ndarray
    scale: float


def blend(a: Keyframe, b: Keyframe, t: float, place: bool = True):
    """Positions, colours and normals at ``t`` in [0, 1] between two keyframes (``t=0`` gives ``a``
    exactly, ``t=1`` gives ``b``). With ``place=False`` the result stays in the normalised frame."""
    local = (1.0 - t) * a.local + t * b.local
    colors = (1.0 - t) * a.colors + t * b.colors
    normals = (1.0 - t) * a.normals + t * b.normals
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    if t == 0.0:
        local, colors, normals = a.local, a.colors, a.normals
    elif t == 1.0:
        local, colors, normals = b.local, b.colors, b.normals
    if not place:
        return local, colors, normals
    scale = a.scale ** (1.0 - t) * b.scale ** t
    translation = (1.0 - t) * a.translation + t * b.translation
    return local * scale + translation, colors, normals
