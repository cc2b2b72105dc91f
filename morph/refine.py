"""Refinement after the paper's ray shrink (stage 2): a faithful fit where search lines cannot reach.

The paper's rays toward a slice's reference point cannot reach the inside of a bowl, the underside of
an overhang or a waist (its Fig. 8, section 5.2 (2)). Moving lattice points in space toward the surface
(Kobbelt et al.'s shrink-wrapping, Blender's Shrinkwrap, non-rigid ICP) keeps bridging such regions and
folds the lattice where two sheets compete for the same points. The refinement therefore places the
lattice through a **map from the sphere onto the source** whenever the source allows one:

* **one closed, manifold, genus-0 body** (after welding coincident vertices): the source is mapped
  bijectively onto the unit sphere (:mod:`morph.spherical`: conformalized mean-curvature flow, Mobius
  centring, then a density-equalising flow so that every region of the surface, cavities and limbs
  included, gets its share of the sphere). The map is turned to the lattice frame by the rotation that
  best matches the stage-1 ray hits (Kabsch), so the paper's layout is kept: ring ``r`` near the
  heights the paper's slices give it, column 0 toward the frame's ``x``. Each lattice point's
  direction on the unit sphere is then looked up in the map: its source triangle and barycentrics
  give its position (exactly on the source) and its attributes by the fit's rules. Because the
  lattice's own grid cannot fold on the sphere and the map is one-to-one, lattice points keep their
  order on the surface; the inside of a vase, the hollow under a cap and a waist are reached because
  they are part of the map. Everything is invariant under rotating, translating and scaling the source
  together with the lattice frame.
* **anything else** (several bodies, holes, handles, non-manifold edges): the envelope refinement of
  :mod:`morph.refine_envelope` (two-sided non-rigid ICP on the stage-1 lattice), and the fit report's
  uncovered share says what it leaves.

Lattice points the user placed (``[[fit.pin]]`` and ``[[fit.destination]]``) keep their stage-1 place.
"""

from __future__ import annotations

import time

import numpy as np

from .attributes import attributes_at
from .closest import ClosestPointIndex
from .lattice import STATUS_DESTINATION, STATUS_PINNED, STATUS_REFINED, Lattice, unit_points
from .refine_envelope import refine_envelope
from . import spherical


def frame_rotation(sphere_pts: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Rotation ``R`` (3, 3) minimising ``sum |R s_i - d_i|^2`` (Kabsch, no reflection)."""
    u, _, vt = np.linalg.svd(sphere_pts.T @ directions)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    return vt.T @ np.diag([1.0, 1.0, d]) @ u.T


def refine_spherical(mesh, lattice: Lattice, settings) -> tuple[Lattice, dict]:
    """The spherical-map refinement (module doc); ``(new lattice, stats)``."""
    t0 = time.perf_counter()
    v, f = mesh.welded
    area = spherical._face_areas(v, f)
    s = spherical.conformal_flow(v, f)
    s = spherical.mobius_centre(s, f, area)
    s, eq = spherical.equalise_density(s, f, area)
    t_map = time.perf_counter()
    hit = lattice.face >= 0
    hit_sphere = spherical._normalise(np.einsum("kj,kjd->kd", lattice.bary[hit], s[f[lattice.face[hit]]]))
    directions = unit_points(lattice.rows, lattice.cols) @ lattice.ellipsoid.world_from_local.T
    rot = frame_rotation(hit_sphere, directions[hit])
    face, bary = spherical.locate(s, f, directions @ rot)
    positions = np.einsum("kj,kjd->kd", bary, mesh.vertices[mesh.faces[face]])
    status = np.full(lattice.n_points, STATUS_REFINED, dtype=np.int8)
    keep = np.isin(lattice.status, (STATUS_PINNED, STATUS_DESTINATION))
    if keep.any():
        positions[keep], face[keep], bary[keep] = lattice.positions[keep], lattice.face[keep], lattice.bary[keep]
        status[keep] = lattice.status[keep]
    at = attributes_at(mesh, face, bary, settings.vertex_average)
    out = lattice.replace(positions=positions, normals=at.normals, colors=at.colors, uv=at.uv, status=status,
                          color_case=at.case, face=face, bary=bary, material=at.material)
    misfit = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", hit_sphere @ rot.T, directions[hit]), -1, 1)))
    return out, {"method": "spherical map (conformalized mean-curvature flow, Mobius centring, "
                           "density equalisation), turned to the stage-1 hits",
                 "iterations": int(eq["iterations"]), "density_spread": eq["density_spread"],
                 "stage1_misfit_deg": {"mean": float(misfit.mean()), "p95": float(np.percentile(misfit, 95))},
                 "map_ms": (t_map - t0) * 1e3, "time_ms": (time.perf_counter() - t0) * 1e3}


def refine(mesh, lattice: Lattice, settings, closest: ClosestPointIndex | None = None) -> tuple[Lattice, dict]:
    """Refine ``lattice`` onto ``mesh`` (module doc); returns ``(new lattice, stats dict)``."""
    v, f = mesh.welded
    why = spherical.is_sphere_like(f, len(v))
    if why is None and settings.refine_method in ("auto", "spherical"):
        return refine_spherical(mesh, lattice, settings)
    if settings.refine_method == "spherical":
        from .errors import MorphInputError

        raise MorphInputError(f"{mesh.path}: fit.refine_method = 'spherical' needs one closed genus-0 body ({why})")
    out, stats = refine_envelope(mesh, lattice, settings, closest)
    stats["why_not_spherical"] = why or "refine_method = 'envelope'"
    return out, stats
