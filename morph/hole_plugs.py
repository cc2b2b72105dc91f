"""Holes of the spherical map's body that another body plugs: eyes in their sockets.

A character's eyes are often separate bodies seen through holes in the head (Suzanne: each eye is an
open dome behind its socket, a third of it showing through the hole and standing out of it). The
spherical map keeps the largest body and closes each hole by a flat fan (:mod:`morph.sphere_mesh`), so
the lattice spans the socket flat and misses the eye it shows. Here a hole counts as **plugged** where
rays along its axis (the fan's mean normal), forward and back from most of the fan (``PLUG_SHARE``),
reach a left-out body within the hole's radius: that body fills the hole as seen through it. A lattice
point that the map puts on the fan of a plugged hole is moved along that axis (one direction for the
whole hole, so that the points keep their order), forward or back, to the nearest point of a left-out
body that the ray reaches within the hole's radius, where it takes that point's attributes. Rays are cast
against the whole source, so a left-out body behind the head's own surface is not reached through it.
The part of a plugged body hidden inside the kept one stays uncovered (the fit report says how much); a
hole no left-out body plugs (an open neck) keeps its fan. Nothing moves on meshes of one body.

Measured on Suzanne at 64x128: Chamfer 0.106% -> 0.076% of the diagonal, F-score at 0.5% 0.960 -> 0.982,
uncovered area 4.5% -> 3.0%, normals 8.6 -> 8.2 degrees, no flipped face. The hidden two thirds of each
eye lie up to 3.0% of the diagonal from the outer envelope (head and visible eyes), which bounds the
Hausdorff distance of any lattice on that envelope (3.47%). A closed lattice cannot reach them without
folding: each socket's rim lies on its eye (within 0.02-0.36% of the diagonal), so a sheet into the
eye's hidden part must run between rim and eye and come back out along the eye, and that inner sheet
faces the eye (flipped triangles by the report's test).
"""

from __future__ import annotations

import numpy as np

from .mesh_io import connected_components

#: a hole is plugged where rays along its axis from the centres of its fan's triangles and from its
#: centre reach a left-out body within the hole's radius for at least this share of them (Suzanne's eye
#: sockets: all; a handle across a hole, a strip of them; a prop beside a neck, none)
PLUG_SHARE = 0.5


class HolePlugs:
    """The plugged holes of a :class:`morph.sphere_mesh.SphereMesh` made from ``vertices``/``faces`` (the
    source's faces, which ``caster`` holds; a callable that makes the caster, called only where a hole
    and a left-out body are there to test): per face of the repaired mesh, the radius ``radius`` ``(m,)``
    of the plugged hole it closes (0 elsewhere) and that hole's axis ``axis`` ``(m, 3)`` (the fan's
    area-weighted normal: one direction per hole, so that the rays keep the points' order on the plug)."""

    def __init__(self, sm, vertices: np.ndarray, faces: np.ndarray, caster):
        self.vertices, self.faces = np.asarray(vertices, dtype=np.float64), np.asarray(faces)
        self.radius = np.zeros(len(sm.faces))
        self.axis = np.zeros((len(sm.faces), 3))
        self.left_out = sm.left_out_mask(len(faces))
        self.count = 0          # plugged holes
        self.plugging_faces = np.zeros(0, dtype=np.int64)     # left-out faces the plugged holes' probes reach
        self.caster = None
        cap = np.flatnonzero(sm.source_face < 0)
        if not len(cap) or not len(sm.left_out_faces):
            return
        self.caster = caster()
        centre = sm.faces[cap, 2]
        for c in np.unique(centre):
            fan = cap[centre == c]
            t = sm.vertices[sm.faces[fan]]
            n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]).sum(axis=0)
            axis = n / max(float(np.linalg.norm(n)), 1e-300)
            r = float(np.linalg.norm(t[:, 0] - sm.vertices[c], axis=1).max())
            probe = np.concatenate([t.mean(axis=1), sm.vertices[c][None]])
            found, pick, hits = self._cast(probe, np.broadcast_to(axis, probe.shape), np.full(len(probe), r))
            if found.mean() >= PLUG_SHARE:
                self.radius[fan], self.axis[fan] = r, axis
                self.count += 1
                self.plugging_faces = np.union1d(self.plugging_faces, hits.face[pick[found]])

    def _cast(self, origins, axes, reach):
        """Rays from ``origins`` along ``axes`` and back, up to ``reach``: per origin whether one reaches
        a left-out body, and which ray (index into the hits) reached it first, and the hits."""
        k = len(origins)
        hits = self.caster.intersect(np.concatenate([origins, origins]), np.concatenate([axes, -axes]),
                                     np.concatenate([reach, reach]))
        ok = hits.hit & self.left_out[np.maximum(hits.face, 0)]
        t_hit = np.where(ok, hits.t, np.inf).reshape(2, k)
        way = np.argmin(t_hit, axis=0)
        return np.isfinite(t_hit[way, np.arange(k)]), way * k + np.arange(k), hits

    @property
    def any(self) -> bool:
        return bool(self.radius.any())

    def every_body_plugs(self, welded_faces: np.ndarray) -> bool:
        """Whether every left-out body plugs a hole: a probe of a plugged hole reaches it (Suzanne's two
        eyes; not a prop beside the model, nor a bucket's handle). The bodies are the left-out faces
        joined by shared vertices of ``welded_faces`` (the source's faces, coincident vertices merged)."""
        out = np.flatnonzero(self.left_out)
        if not len(out) or not self.count:
            return False
        f = welded_faces[out]
        body = connected_components(f, int(f.max()) + 1)
        reached = np.zeros(body.max() + 1, dtype=bool)
        reached[body[np.searchsorted(out, self.plugging_faces)]] = True
        return bool(reached.all())

    def plug(self, positions: np.ndarray, faces: np.ndarray):
        """For points ``positions`` ``(k, 3)`` on faces ``faces`` ``(k,)`` of the repaired mesh: a mask of
        those moved onto a plugging body, and their positions, source faces and barycentrics there."""
        r = self.radius[faces]
        on = np.flatnonzero(r > 0)
        moved = np.zeros(len(faces), dtype=bool)
        if not len(on):
            return moved, np.zeros((0, 3)), np.zeros(0, dtype=np.int64), np.zeros((0, 3))
        found, pick, hits = self._cast(positions[on], self.axis[faces[on]], r[on])
        moved[on[found]] = True
        pick = pick[found]
        face, bary = hits.face[pick], hits.bary[pick]
        return moved, np.einsum("kj,kjd->kd", bary, self.vertices[self.faces[face]]), face, bary
