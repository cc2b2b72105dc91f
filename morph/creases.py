"""The source's creases as arcs on the spherical map: where the flip repair's crease round
(:func:`morph.flip_repair.repair_flips`, ``creases=``) puts lattice points onto a crease.

A lattice triangle whose corners lie on two facets of a sharp edge stands across it, with a normal
between the two: on a faceted model (the quaternius Triceratops, Suzanne) most of the fit's normal
deviation is there (Triceratops: 64% of the lattice's area, 95% of the deviation). A lattice point on
the crease itself belongs to both facets, so the triangles on either side of it each lie in one.

The map (:mod:`morph.spherical`) is linear on each source triangle, seen from the centre of the sphere,
so the image of a source edge is the great-circle arc between its two corners' directions: a direction
on that arc is placed exactly on the edge, and one at an end of it exactly on the corner.
"""

from __future__ import annotations

import numpy as np

from .spherical import cross, dot_as_einsum, face_across, gather, normalise, row_norm


class CreaseArcs:
    """The creases (edges whose faces' normals differ by more than ``min_deg``) of the map's mesh ``sm``
    (a :class:`morph.sphere_mesh.SphereMesh`, of a source with ``source_faces`` faces; map ``s``)."""

    def __init__(self, s: np.ndarray, sm, source_faces: int, min_deg: float):
        f, source_face = sm.faces, sm.source_face
        self.s, self.f = s, f
        self.vertices, self.source_face = sm.vertices, source_face
        t = sm.vertices[f]
        n = normalise(cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]))
        self.across = face_across(f)
        other = np.maximum(self.across, 0)
        cos = np.einsum("kd,kjd->kj", n, n[other])
        # (per face and corner: the edge opposite that corner is a crease)
        self.crease = (self.across >= 0) & (cos < np.cos(np.radians(min_deg))) & (source_face[other] >= 0)
        self.crease &= (source_face >= 0)[:, None]
        self.own = sm.map_faces(source_faces)
        self.count = int(self.crease.sum()) // 2
        # source faces with a crease among their edges or those of the faces across them
        near = self.crease.any(axis=1)
        near = near | (near[np.maximum(self.across, 0)] & (self.across >= 0)).any(axis=1)
        self.near_face = (self.own >= 0) & near[np.maximum(self.own, 0)]

    def project(self, q: np.ndarray, source_face: np.ndarray, count: int) -> tuple:
        """For directions ``q (v, 3)`` placed on ``source_face (v,)``: the ``count`` nearest points
        ``(v, count, 3)`` of the crease arcs of that face and the three across its edges, and their
        angles from ``q`` ``(v, count)`` (``inf`` where there are fewer; the point is then ``q``); and
        where each lies on the source, as the map puts it: ``(positions (v, count, 3), source faces (v,
        count), barycentrics (v, count, 3))``, on the arc's edge (the map is linear along it, seen from
        the centre: a point at angles ``a`` and ``b`` from its ends divides the edge as ``sin a : sin b``),
        in one of its two faces (the other would name the same point), or at its corner."""
        k = self.own[np.maximum(source_face, 0)]
        k = np.where(source_face >= 0, k, -1)
        near = np.concatenate([k[:, None], np.where(k[:, None] >= 0, self.across[np.maximum(k, 0)], -1)], axis=1)
        ok_face = near >= 0
        fk = np.maximum(near, 0)                                           # (v, 4)
        tri = gather(self.f, fk)                                           # (v, 4, 3)
        a = np.stack([tri[:, :, (c + 1) % 3] for c in range(3)], axis=2)  # (v, 4, 3): edge opposite corner c
        b = np.stack([tri[:, :, (c + 2) % 3] for c in range(3)], axis=2)
        ok = self.crease[fk] & ok_face[:, :, None]
        lo, hi = np.minimum(a, b).reshape(len(q), -1), np.maximum(a, b).reshape(len(q), -1)   # the same way round
        ok = ok.reshape(len(q), -1)
        # the nearest point of each crease arc, worked out on those only (a third to a half of the 12 on the
        # repository's meshes); the others stay at an infinite angle, with the corner itself as their point,
        # so the order, the duplicates dropped and the points kept are those of working out all 12
        rows, cols = np.nonzero(ok)
        pa, pb = gather(self.s, lo[rows, cols]), gather(self.s, hi[rows, cols])     # (arcs, 3)
        qq = gather(q, rows)
        nrm = cross(pa, pb)
        nrm = nrm / np.maximum(row_norm(nrm), 1e-300)[..., None]
        pk = qq - dot_as_einsum(qq, nrm)[..., None] * nrm
        pk = pk / np.maximum(row_norm(pk), 1e-300)[..., None]
        # beyond an end of the arc: that end (the source's corner)
        inside = (dot_as_einsum(cross(pa, pk), nrm) >= 0) & (dot_as_einsum(cross(pk, pb), nrm) >= 0)
        end = np.where((dot_as_einsum(qq, pa) >= dot_as_einsum(qq, pb))[..., None], pa, pb)
        pk = np.where(inside[..., None], pk, end)
        # the edge's split (0 at the ``lo`` end) and the face it is an edge of
        sin_a, sin_b = row_norm(cross(pa, pk)), row_norm(cross(pk, pb))
        ang = np.full(ok.shape, np.inf)
        ang[rows, cols] = np.arccos(np.clip(dot_as_einsum(qq, pk), -1, 1))
        p = np.repeat(q[:, None, :], ok.shape[1], axis=1)                 # (v, 12, 3)
        p[rows, cols] = pk
        t = np.zeros(ok.shape)
        t[rows, cols] = np.where(inside, sin_a / np.maximum(sin_a + sin_b, 1e-300), (pk == pb).all(axis=1).astype(np.float64))
        edge_face = np.repeat(fk, 3, axis=1)                                # (v, 12)
        first = np.argsort(ang, axis=1, kind="stable")
        p = np.take_along_axis(p, first[..., None], axis=1)
        ang = np.take_along_axis(ang, first, axis=1)
        # the same point twice (an edge of two of the faces, or two arcs clamped to one corner): once
        dup = np.zeros(ang.shape, dtype=bool)
        dup[:, 1:] = (p[:, 1:] == p[:, :-1]).all(axis=2)
        ang = np.where(dup, np.inf, ang)
        order = np.argsort(ang, axis=1, kind="stable")[:, :count]
        p = np.take_along_axis(p, order[..., None], axis=1)
        ang = np.take_along_axis(ang, order, axis=1)
        # (the edge of each point kept, through both orders)
        pick = np.take_along_axis(first, order, axis=1)
        lo, hi, t, edge_face = (np.take_along_axis(x, pick, axis=1) for x in (lo, hi, t, edge_face))
        p = np.where(np.isfinite(ang)[..., None], p, q[:, None, :])
        corners = gather(self.f, edge_face)                                 # (v, count, 3)
        bary = np.where(corners == lo[..., None], (1.0 - t)[..., None], 0.0) + np.where(corners == hi[..., None], t[..., None], 0.0)
        pos = np.einsum("vcj,vcjd->vcd", bary, gather(self.vertices, corners))
        face = self.source_face[edge_face]
        if p.shape[1] < count:
            pad = count - p.shape[1]
            p = np.concatenate([p, np.repeat(q[:, None, :], pad, axis=1)], axis=1)
            ang = np.concatenate([ang, np.full((len(q), pad), np.inf)], axis=1)
            pos = np.concatenate([pos, np.zeros((len(q), pad, 3))], axis=1)
            face = np.concatenate([face, np.full((len(q), pad), -1)], axis=1)
            bary = np.concatenate([bary, np.zeros((len(q), pad, 3))], axis=1)
        return p, ang, (pos, face, bary)
