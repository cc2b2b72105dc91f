"""The fit runs in the lattice's own frame, on coordinates rounded to a fixed grid, so that it is exactly
covariant: a source turned, moved and scaled together with its lattice frame gives the same lattice
turned, moved and scaled (the refinement issue's consistency criterion, 0.1% of the diagonal).

Without it, a turned copy's coordinates differ from the turned coordinates in their last bits, and the
fit amplifies that: the ray casts (float32) graze edges differently, the spherical map's 30 Newton
steps drift by about 1e-8, two near-flat lattice triangles start flipped in one copy and not in the
other, and the flip repair moves different points (blub: 1% of the points more than 0.1% apart, at
most 2.5% of the diagonal; Male_Casual 11%). In the frame of :func:`morph.fit.choose_ellipsoid`
(origin at its centre, axes its axes, unit its largest radius), both copies round to the same grid
points unless a coordinate lies within its last bits of a grid boundary (about one chance in 10^7 per
coordinate with ``GRID``), and the same input gives the same output.

The lattice comes back in world coordinates; points whose face and barycentrics put them on the
source are placed there on the source itself, so the grid's rounding (at most ``GRID / 2`` of the
largest radius) does not move them off it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .lattice import Ellipsoid, Lattice

#: coordinates in the frame are rounded to multiples of this (the frame's unit is the ellipsoid's
#: largest radius)
GRID = 2.0 ** -30


@dataclass(frozen=True)
class FitFrame:
    """The lattice's frame: world point ``p`` is ``(p - origin) @ rotation / unit`` in it."""

    origin: np.ndarray
    rotation: np.ndarray
    unit: float

    @classmethod
    def of(cls, ellipsoid: Ellipsoid) -> "FitFrame":
        return cls(np.asarray(ellipsoid.center, dtype=np.float64), np.asarray(ellipsoid.world_from_local, dtype=np.float64),
                   float(np.max(ellipsoid.radii)))

    def point(self, p) -> np.ndarray:
        """World point(s) in the frame, rounded to the grid."""
        local = (np.asarray(p, dtype=np.float64) - self.origin) @ self.rotation / self.unit
        return np.round(local / GRID) * GRID

    def world(self, local: np.ndarray) -> np.ndarray:
        return self.unit * (np.asarray(local) @ self.rotation.T) + self.origin

    def mesh(self, mesh):
        """The source in the frame (vertices on the grid, normals turned)."""
        return replace(mesh, vertices=self.point(mesh.vertices), normals=mesh.normals @ self.rotation)

    def settings(self, s):
        """The fit settings in the frame: no rotation, and every point the user gave turned into it."""
        tup = lambda p: tuple(float(x) for x in self.point(p))   # noqa: E731
        return s.replace(
            rotation=(0.0, 0.0, 0.0),
            center=None if s.center is None else tup(s.center),
            radii=None if s.radii is None else tuple(float(r) / self.unit for r in s.radii),
            reference=tuple(replace(r, point=tup(r.point)) for r in s.reference),
            arc=tuple(replace(a, point=tup(a.point)) for a in s.arc),
            destination=tuple(replace(d, point=tup(d.point)) for d in s.destination),
            pin=tuple(replace(p, point=tup(p.point)) for p in s.pin))

    def lattice(self, lat: Lattice, local_mesh, mesh) -> Lattice:
        """A lattice fitted in the frame (to ``local_mesh``) back in world coordinates, on ``mesh``."""
        positions = self.world(lat.positions)
        on = lat.face >= 0
        if on.any():   # points on the source: there on the source itself, off the grid's rounding
            surface = np.einsum("kj,kjd->kd", lat.bary[on], local_mesh.vertices[local_mesh.faces[lat.face[on]]])
            exact = np.linalg.norm(surface - lat.positions[on], axis=1) <= 1e-12
            idx = np.flatnonzero(on)[exact]
            positions[idx] = np.einsum("kj,kjd->kd", lat.bary[idx], mesh.vertices[mesh.faces[lat.face[idx]]])
        e = lat.ellipsoid
        ellipsoid = Ellipsoid(center=self.world(np.asarray(e.center)[None])[0], radii=self.unit * np.asarray(e.radii),
                              world_from_local=self.rotation @ np.asarray(e.world_from_local))
        return lat.replace(positions=positions, normals=lat.normals @ self.rotation.T,
                           reference=self.world(lat.reference), ellipsoid=ellipsoid)
