"""Refinement after the paper's ray shrink (stage 2): a faithful fit where search lines cannot reach.

The paper's rays toward a slice's reference point cannot reach the inside of a bowl, the underside of
an overhang or a waist (its Fig. 8, section 5.2 (2)). Moving lattice points in space toward the surface
(Kobbelt et al.'s shrink-wrapping, Blender's Shrinkwrap, non-rigid ICP) keeps bridging such regions and
folds the lattice where two sheets compete for the same points. The refinement therefore places the
lattice through a **map from the sphere onto the source** whenever the source allows one:

* **one closed, manifold, genus-0 body** (after welding coincident vertices): the source is mapped
  bijectively onto the unit sphere (:mod:`morph.spherical`: conformalized mean-curvature flow, Mobius
  centring, then a density-equalising flow so that every region of the surface, cavities and limbs
  included, gets its share of the sphere; where the conformal map squeezes limbs past what the flow can
  open, the progressive embedding of :mod:`morph.sphere_embed` starts it instead, and a stretch
  relaxation (:mod:`morph.sphere_stretch`) brings it toward the same curvature weight). The map is turned to
  the lattice frame by the rotation that best matches the stage-1 ray hits (Kabsch), so the paper's
  layout is kept: ring ``r`` near the heights the paper's slices give it, column 0 toward the frame's
  ``x`` (with ``[fit] rings = "surface"``, the rings are spaced evenly along the surface instead, where
  that leaves no more of it uncovered: :func:`surface_even_latitudes`; a closer fit of each model, but
  its rows no longer land on the same heights of different models); near each pole the columns are
  turned on the sphere so that the pole's fan is as even on the
  surface as on the sphere (all the way, or half or a quarter of it), where that mends more than it
  harms (:mod:`morph.pole_caps`). Each lattice
  point's direction on the unit sphere is then looked up in the map: its source triangle and
  barycentrics give its position (exactly on the source) and its attributes by the fit's rules. Because the lattice's own grid cannot fold on the sphere and the map is one-to-one, lattice
  points keep their order on the surface; the inside of a vase, the hollow under a cap and a waist are
  reached because they are part of the map. Where the map leaves more than ``MAX_UNCOVERED`` of the
  source uncovered (its density equalisation stalls on the tiny faces of a squeezed flipper or foot),
  the lattice is evened out on the source through the map (:mod:`morph.lattice_relax`), and kept if
  that cuts the uncovered share by a fifth or more. It moves the lattice off the layout the models
  share, so it is the last resort before the envelope (which is kept where it still covers more).
  Lattice triangles still left facing away from the surface (across a horn tip or a crease), then
  those left thin (a minimum angle under 2 degrees, where the equalised map shears), have their
  corners moved on the sphere (:mod:`morph.flip_repair`); not where the envelope's lattice is kept.
  Where a few flipped ones are left, the lattice is relaxed within a few rings of them and repaired
  again (:func:`_repair`). Last, the corners of triangles turned more than 30 degrees from the surface
  are moved where that lines them up (the repair's alignment round: spot's normals 8.3 -> 7.1 degrees),
  and the corners of triangles that stand across a crease of the source go onto it (the crease round,
  :mod:`morph.creases`: Suzanne's normals 8.2 -> 6.4 degrees, the Vase's 4.8 -> 2.9).
  Where the conformal map's lattice is still left with flipped triangles after its repair, or stays more
  than ``FAR_SAMPLE`` from a part of the source (a thin fin's tip), the whole refinement runs again from
  the progressive embedding, whose lattice is kept where it leaves fewer flipped triangles, or as many
  and nothing as far (:func:`_second_try_from_embedding`: blub's fins and tail, a fish's fin tips); the
  two are compared before the alignment and crease rounds, which run on the one kept (:class:`_MapFit`).
  Everything is invariant under rotating, translating and scaling the source together with the lattice
  frame.
  Where another body plugs a hole of the kept one (eyes in their sockets), the lattice points on the
  hole's fan are moved onto it (:mod:`morph.hole_plugs`). A source of a few hundred faces whose map
  leaves too much uncovered is mapped again through its 1-to-4 split (:func:`_refine_split`).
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
from .errors import MorphInputError
from .lattice import STATUS_DESTINATION, STATUS_PINNED, STATUS_REFINED, Lattice, faces_touching, unit_points
from .flip_repair import MIN_ANGLE_DEG, corner_cosines, flipped_faces, repair_flips
from .creases import CreaseArcs
from .hole_plugs import HolePlugs
from .pole_caps import even_pole_caps
from .lattice_relax import relax_density
from .refine_envelope import refine_envelope
from .raycast import MitsubaRayCaster
from .source_split import split_levels, split_source, to_child, to_parent
from .sphere_embed import FINE_LEVEL, progressive_embedding
from .sphere_stretch import relax_stretch
from .report import min_angles, triangle_angles
from . import spherical
from .sphere_mesh import SphereMesh, sphere_mesh


#: the most a surface normal should turn between neighbouring lattice points, radians (density_weight)
CURVATURE_TURN = 0.5


#: at most this many times the even share of lattice points per area (noisy curvature of slivers).
#: A lower cap for the density equalisation alone, over 5 turns of the lattice frame, is better on some
#: meshes and worse on others (4: penguin 8-16 -> 3-7 flipped, blub 3-5 -> 3-7; 6: LeePerrySmith 0-1 ->
#: 0-3; 8: penguin 4-10, Hausdorff up to 3.6%): the residual flips move with it, no value removes them
MAX_DENSITY_GAIN = 16.0


#: a conformal map whose 5-95% spread of log density (against the wanted density) exceeds this is not
#: equalised (tiny triangles of squeezed limbs); the progressive embedding is used instead
MAX_CONFORMAL_SPREAD = 18.0

#: sweeps of the stretch relaxation of the progressive embedding's map toward the curvature weight:
#: ``(on a mesh of at most morph.sphere_embed.FINE_LEVEL vertices, on a finer one)``; the coarse one is
#: the embedding's last coarse level (Triceratops, Male_Casual), a finer one's map was balanced on those
#: levels (the synthetic dumbbell's 9218 vertices, about 60 ms a sweep). 8 against 3 on a coarse one,
#: over 5 turns of the lattice frame (median):
#: Triceratops' Hausdorff 1.80 -> 1.69%, normals 6.66 -> 6.54 degrees, 0 flipped in all; Male_Casual's
#: flipped 34 -> 24, normals 12.6 -> 12.1 degrees, Hausdorff 2.00 -> 1.73%, angles >= 2 degrees 0.974 ->
#: 0.977; with 12, a turn of Triceratops' frame left 2 flipped
STRETCH_SWEEPS = (8, 3)

#: a conformal map whose flat triangles cover less than this share of the sphere's area has collapsed
#: (an inscribed cube still covers 64%); the progressive embedding is used instead
MIN_SPHERE_COVER = 0.5

#: a spherical map that leaves more of the source than this farther than 0.5% of the diagonal from the
#: lattice is compared with the envelope refinement, and the better of the two is kept
MAX_UNCOVERED = 0.03


def frame_diagonal(mesh, lattice: Lattice) -> float:
    """The diagonal of the source's box in the lattice frame: turns with the source and the frame."""
    local = mesh.vertices @ lattice.ellipsoid.world_from_local
    return float(np.linalg.norm(local.max(axis=0) - local.min(axis=0)))


#: the lattice's closest-point index for :func:`uncovered_share` splits only triangles larger than this
#: percentile of their sizes (the exact queries' answers do not depend on it; the index is built for every
#: check, 6 to 9 a refinement, and fewer sites build faster: a refinement's checks, replayed, spot 178 ->
#: 127 ms, Male_Casual 209 -> 114, the same shares)
UNCOVERED_SITE_PERCENTILE = 90


def _coverage_samples(mesh, lattice: Lattice, samples: int, faces):
    """Uniform samples ``(samples, 3)`` of the source (fixed seed; ``faces``: of those source faces, a mask
    or indices, all where None), the diagonal of the box in the lattice frame and the lattice's
    closest-point index, for the coverage checks."""
    from .closest import sample_surface

    pts, _ = sample_surface(mesh.vertices, mesh.faces if faces is None else mesh.faces[faces], samples, seed=3)
    index = ClosestPointIndex(lattice.positions, lattice.faces, site_percentile=UNCOVERED_SITE_PERCENTILE)
    return pts, frame_diagonal(mesh, lattice), index


def uncovered_share(mesh, lattice: Lattice, samples: int = 2048, faces: np.ndarray | None = None) -> float:
    """Share of the source's area (uniform samples, fixed seed) farther than 0.5% of the diagonal (of
    the box in the lattice frame) from the lattice: the fit report's ``uncovered_area_share`` on fewer
    samples. A sample is covered where one of the triangles of the lattice index's 8 nearest sites is
    that near (:meth:`ClosestPointIndex.bound_within`); the others get the exact answer, but not where
    more than a tenth are left (a lattice with long thin triangles makes those slow: then the 8 nearest
    sites' answer, which can only overstate). ``faces``: the source faces to sample (a mask or indices;
    all by default)."""
    pts, diagonal, index = _coverage_samples(mesh, lattice, samples, faces)
    thr = 0.005 * diagonal
    far = ~index.bound_within(pts, thr, k=8)
    if 0 < far.sum() <= 0.1 * samples:
        far[far] = index.distance_within(pts[far], thr) > thr
    return float(far.mean())


#: a source sample farther than this share of the diagonal from the conformal map's lattice (the star-like
#: tier's Hausdorff limit) marks a thin part that map left short: the progressive embedding is tried too
#: (:func:`_second_try_from_embedding`; a fish's fins about 0.09 of its length across: 3.1%, the
#: embedding's 0.74%; the repository's meshes 0.4-1.1% on the bodies the map keeps). That is at the
#: issue's 64 x 128 lattice (``FAR_POINTS`` points); a coarser lattice, whose spacing is larger, gets it
#: times the spacing's ratio (a 32 x 64 lattice: 4%): LeePerrySmith's 32 x 64 lattice is 2.3% from its
#: farthest sample, and the embedding was tried for nothing (1.1 -> 5.0 s)
FAR_SAMPLE = 0.02
FAR_POINTS = 64 * 128 + 2


def far_limit(lattice: Lattice) -> float:
    """``FAR_SAMPLE`` for this lattice's resolution (share of the diagonal)."""
    return FAR_SAMPLE * max(1.0, float(np.sqrt(FAR_POINTS / lattice.n_points)))


def farthest_sample(mesh, lattice: Lattice, samples: int = 2048, faces: np.ndarray | None = None) -> float:
    """The largest distance from :func:`uncovered_share`'s samples (``faces``: of those source faces) to
    the lattice, as a share of the diagonal of the box in the lattice frame: exact where it is above
    :func:`far_limit`, and at most that otherwise (then an upper bound); where more than a tenth of the
    samples are that far, that bound."""
    pts, diagonal, index = _coverage_samples(mesh, lattice, samples, faces)
    # (the best of the triangles of the 8 nearest sites bounds each; exact where that is beyond the limit)
    d = index.query(pts, k=8, exact=False).distance
    far = np.flatnonzero(d > far_limit(lattice) * diagonal)
    if 0 < len(far) <= 0.1 * samples:
        d[far] = index.query(pts[far]).distance
    return float(d.max()) / diagonal


#: the lattice relaxation (:mod:`morph.lattice_relax`) is kept where it leaves at most this share of
#: the uncovered area the map alone leaves
RELAX_KEEP = 0.8


#: how far the rings may move from their even latitudes toward those of their stage-1 hits (tried in
#: this order after 0), and how much more uncovered area that may cost
LAYOUT_PULLS = (0.25, 0.5, 0.75, 1.0)
LAYOUT_SLACK = 0.005


def _slack_limit(share: float) -> float:
    """The most uncovered share a layout pull or a pole-cap correction may leave, from ``share`` before
    it: ``LAYOUT_SLACK`` more, and not past ``MAX_UNCOVERED`` where the map was within it (a map that
    covers well enough is not pushed past the envelope check)."""
    return share + LAYOUT_SLACK if share > MAX_UNCOVERED else min(share + LAYOUT_SLACK, MAX_UNCOVERED)


def ring_latitudes(hit_local: np.ndarray, hit_index: np.ndarray, rows: int, cols: int, pull: float) -> np.ndarray:
    """Polar angle ``(rows,)`` of each lattice ring on the map: the median polar angle (in the lattice
    frame) of the ring's stage-1 hits, made increasing and blended with the even spacing by ``pull``.
    This keeps the paper's layout: ring ``r`` lies where the paper's slice ``r`` cut the model, on every
    model, so rows of different heads land on corresponding heights."""
    return blend_latitudes(slice_latitudes(hit_local, hit_index, rows, cols), rows, pull)


def slice_latitudes(hit_local: np.ndarray, hit_index: np.ndarray, rows: int, cols: int) -> np.ndarray | None:
    """:func:`ring_latitudes`' median polar angle of each ring's stage-1 hits, made increasing (None
    where fewer than two rings have hits): the same for every pull."""
    ring = hit_index // cols
    on_ring = ring < rows
    theta = np.arccos(np.clip(hit_local[on_ring, 1], -1, 1))
    r = ring[on_ring]
    med = np.full(rows, np.nan)
    for k in np.unique(r):
        med[k] = np.median(theta[r == k])
    known = np.flatnonzero(np.isfinite(med))
    if len(known) < 2:
        return None
    med = np.interp(np.arange(rows), known, med[known])
    # increasing, with at least a tenth of the even spacing between rings, and off the poles
    gap = 0.1 * np.pi / (rows + 1)
    med = np.maximum.accumulate(np.maximum(med, gap * (np.arange(rows) + 1)))
    med = np.minimum(med, np.pi - gap * (rows - np.arange(rows)))
    for k in range(1, rows):
        med[k] = max(med[k], med[k - 1] + gap)
    return med


def blend_latitudes(med: np.ndarray | None, rows: int, pull: float) -> np.ndarray:
    """:func:`ring_latitudes` from the :func:`slice_latitudes` ``med`` (the even rings where None)."""
    even = np.pi * (np.arange(rows) + 1) / (rows + 1)
    if med is None:
        return even
    return _pole_bands_kept((1 - pull) * even + pull * med)


def _pole_bands_kept(theta: np.ndarray) -> np.ndarray:
    """Ring polar angles ``theta`` (changed in place, and returned) with the bands next to the poles kept
    at least in their unfitted shape (the first ring half as far from its pole as the second, as on the
    even grid): closer, their triangles fall under 2 degrees."""
    theta[0] = max(theta[0], 0.5 * theta[1])
    theta[-1] = min(theta[-1], np.pi - 0.5 * (np.pi - theta[-2]))
    return theta


def surface_even_latitudes(positions: np.ndarray, theta: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """Polar angles ``(rows,)`` of rings spaced evenly along the lattice's meridians on the surface, from
    a placement ``positions`` of the lattice with its rings at ``theta``: the mean distance between
    neighbouring rings (and from each pole to its first ring) over the columns is each band's length,
    and the rings go where the bands' summed length is an even share of the whole (the map's sphere
    stretched along the columns, piecewise linearly between the rings). The bands next to the poles keep
    at least their unfitted shape, as in :func:`blend_latitudes`. Ratios of lengths only: invariant
    under turning and scaling the source."""
    # the poles, a ring each (every column meets them), then the rings, from north to south
    chain = np.concatenate([np.broadcast_to(positions[rows * cols], (1, cols, 3)),
                            positions[: rows * cols].reshape(rows, cols, 3),
                            np.broadcast_to(positions[rows * cols + 1], (1, cols, 3))])
    length = np.concatenate([[0.0], np.cumsum(np.linalg.norm(chain[1:] - chain[:-1], axis=2).mean(axis=1))])
    return _pole_bands_kept(np.interp(length[-1] * (np.arange(rows) + 1) / (rows + 1), length,
                                      np.concatenate([[0.0], theta, [np.pi]])))


def frame_rotation(sphere_pts: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Rotation ``R`` (3, 3) minimising ``sum |R s_i - d_i|^2`` (Kabsch, no reflection)."""
    u, _, vt = np.linalg.svd(sphere_pts.T @ directions)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    return vt.T @ np.diag([1.0, 1.0, d]) @ u.T


def max_curvature(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Largest absolute principal curvature per vertex ``(n,)``, from the cotangent mean curvature
    ``H = |K x| / 2A`` and the angle-defect Gaussian curvature ``G``: ``|H| + sqrt(max(H^2 - G, 0))``."""
    k, area = spherical.cot_stiffness(v, f, clip=spherical.COT_CLIP, lo=0.0)
    n = len(v)
    m = np.maximum(spherical.vertex_mass(f, area, n), 1e-300)
    h = np.linalg.norm(k @ v, axis=1) / (2 * m)
    corner = np.radians(triangle_angles(v, f))
    g = (2 * np.pi - np.bincount(f.ravel(), weights=corner.ravel(), minlength=n)) / m
    return h + np.sqrt(np.maximum(h * h - g, 0))


def density_weight(v: np.ndarray, f: np.ndarray, n_points: int, normal_turn: float = CURVATURE_TURN) -> np.ndarray:
    """Per face of the mapped mesh, the share of lattice points it should get: its area times
    ``(kappa h / normal_turn)^2`` clipped to ``[1, MAX_DENSITY_GAIN]``, where ``h`` is the lattice spacing
    if the points were spread evenly and ``kappa`` the face's largest curvature. Where an even lattice
    would let the normal turn by more than ``normal_turn`` radians from one point to the next, points are
    packed closer (a big triangle across a horn or a crease otherwise lies on its side). Dimensionless:
    invariant under scaling."""
    area = spherical.face_areas(v, f)
    kappa = max_curvature(v, f)[f].mean(axis=1)
    h = np.sqrt(area.sum() / n_points)
    return area * np.clip((kappa * h / normal_turn) ** 2, 1.0, MAX_DENSITY_GAIN)


def _conformal_map(v: np.ndarray, f: np.ndarray, weight: np.ndarray) -> tuple[np.ndarray, str | None]:
    """The conformal map of the mesh ``(v, f)`` on the unit sphere, Mobius-centred (a few folded slivers
    unfolded), and why it is not usable (None where it is): collapsed, folded, or squeezing limbs by
    more than ``MAX_CONFORMAL_SPREAD`` against the curvature ``weight``."""
    s = spherical.conformal_flow(v, f)
    s = spherical.mobius_centre(s, f, spherical.face_areas(v, f))
    folds = int(spherical.sphere_flips(s, f).sum())
    if folds:   # a few faces folded by the flow (slivers): unfold them locally if that is enough
        fixed = spherical.untangle(s, f, spherical.adjacency(f, len(s)), np.zeros(len(f), dtype=bool))
        if fixed is not None:
            s, folds = fixed, 0
    spread = spherical.density_spread(s, f, weight)
    cover = float(spherical.face_areas(s, f).sum() / (4 * np.pi)) if np.isfinite(s).all() else 0.0
    if cover < MIN_SPHERE_COVER:   # the flow pinched (a thin bar between two balls): the map collapsed
        return s, f"the conformal map collapses (its triangles cover {100 * cover:.2g}% of the sphere)"
    if folds or spread > MAX_CONFORMAL_SPREAD:
        return s, (f"the conformal map folds {folds} faces" if folds else
                   f"the conformal map squeezes limbs by e^{spread:.0f}")
    return s, None


def refine_spherical(mesh, lattice: Lattice, settings, sm: SphereMesh,
                     closest: ClosestPointIndex | None = None, envelope_share=None,
                     caster=None, embedding: str | None = None) -> tuple[Lattice, dict]:
    """The spherical-map refinement (module doc) through the repaired mesh ``sm``: ``(new lattice, stats)``,
    or ``(None, why not)`` where no usable map was found (:func:`_map_fit`, finished)."""
    fit, why = _map_fit(mesh, lattice, settings, sm, closest, envelope_share, caster, embedding)
    return (None, why) if fit is None else fit.finish()


class _MapFit:
    """A spherical-map refinement up to its flip repair (:func:`_map_fit`): the lattice's ``positions``
    so far, its ``stats`` so far (``"flip_repair"`` without the rounds'), and :meth:`finish`, which runs
    the repair's alignment and crease rounds (:func:`_finishing_rounds`) and makes the lattice with its
    attributes: ``(lattice, stats)``. The rounds run once, on the fit that is kept: the second try
    (:func:`_second_try_from_embedding`), the split source (:func:`_refine_split`) and the envelope
    (:func:`refine`) are weighed against a fit before them (the rounds move points along the surface,
    never farther than 0.5% of the diagonal where they were nearer, and leave no triangle flipped that
    was not; blub's conformal attempt's rounds took 506 ms, the penguin's embedding's 596, for lattices
    that were not kept)."""

    def __init__(self, positions: np.ndarray, stats: dict, finish=None, done: tuple | None = None):
        self.positions, self.stats, self._finish, self._done = positions, stats, finish, done

    @classmethod
    def finished(cls, out: Lattice, stats: dict) -> "_MapFit":
        """A fit whose lattice ``out`` is made already."""
        return cls(out.positions, stats, done=(out, stats))

    def finish(self) -> tuple[Lattice, dict]:
        if self._done is None:
            self._done = self._finish()
        return self._done


def _map_fit(mesh, lattice: Lattice, settings, sm: SphereMesh, closest: ClosestPointIndex | None = None,
             envelope_share=None, caster=None, embedding: str | None = None) -> tuple[_MapFit | None, str | None]:
    """:func:`refine_spherical` up to its flip repair: ``(a _MapFit, None)``, or ``(None, why not)``. The
    map starts from the conformal map, or from the progressive embedding (:mod:`morph.sphere_embed`)
    where that folds or squeezes limbs by more than ``MAX_CONFORMAL_SPREAD``, or where ``embedding``
    (the reason, for the stats) is given. A map that leaves more than ``MAX_UNCOVERED`` uncovered is
    relaxed (:mod:`morph.lattice_relax`), kept where that leaves at most ``RELAX_KEEP`` of the share;
    where ``envelope_share()`` (the envelope refinement's uncovered share, a :class:`_Envelope`, auto
    only; None: never) is still smaller, the caller keeps the envelope's lattice, so the flip repair's
    result is not used (``"flip_repair": None``, and no finishing rounds; the envelope runs on a second
    thread while the repair runs). Lattice points on the fan of a hole that a left-out body plugs are
    moved onto it (:mod:`morph.hole_plugs`; ``caster``: a ray caster over the source, made here if None
    and needed). The rings are the even ones pulled toward the paper's slices as far as coverage allows
    (``"layout_pull"`` in the stats), or with ``[fit] rings = "surface"`` spaced
    evenly along the surface where that leaves no more uncovered (``"layout_pull": None``; ``"layout"``
    says which in words)."""
    t0 = time.perf_counter()
    v, f, source_face = sm.vertices, sm.faces, sm.source_face
    weight = density_weight(v, f, lattice.n_points)
    why = embedding
    if why is None:
        s, why = _conformal_map(v, f, weight)
    if why is None:
        start = "conformalized mean-curvature flow, Mobius centring, density equalisation"
        s, eq = spherical.equalise_density(s, f, weight)
    else:
        # limbs the conformal map squeezes past what equalisation opens: the progressive embedding, then
        # the stretch relaxation toward the curvature weight (the density flow there undid the embedding's
        # balance: Triceratops' normals 18.0 -> 8.2 degrees without it)
        s = progressive_embedding(v, f)
        if s is None:
            return None, f"{why}, and the progressive embedding failed"
        start = f"progressive embedding, as {why}, stretch relaxation"
        sweeps = STRETCH_SWEEPS[0] if len(v) <= FINE_LEVEL else STRETCH_SWEEPS[1]
        s = relax_stretch(s, f, v, sweeps=sweeps, weight=weight)
        eq = {"iterations": sweeps, "density_spread": spherical.density_spread(s, f, weight)}
    t_map = time.perf_counter()
    # the stage-1 hits on faces the map keeps fix its rotation
    own = sm.map_faces(len(mesh.faces))
    hit = (lattice.face >= 0) & (own[np.maximum(lattice.face, 0)] >= 0)
    hit_sphere = spherical.normalise(np.einsum("kj,kjd->kd", lattice.bary[hit], s[f[own[lattice.face[hit]]]]))
    directions = unit_points(lattice.rows, lattice.cols) @ lattice.ellipsoid.world_from_local.T
    rot = frame_rotation(hit_sphere, directions[hit])
    closest = closest or ClosestPointIndex(mesh.vertices, mesh.faces)

    # a ray from the sphere's centre hits the map's face whose central projection holds its direction:
    # Mitsuba's BVH finds it (16k directions on spot's map: 2.8 ms, against 22 ms for the k-d search
    # over face centres, which stays for the directions on or beside an edge: the crease snaps, 13% of
    # spot's, and float32 hits that slip past a vertex)
    map_rays = MitsubaRayCaster(s, f)
    trees = []      # (built once where a query is left for the search)

    def tree():
        if not trees:
            trees.append(spherical.centre_tree(s, f))
        return trees[0]

    def source_caster():
        return caster if caster is not None else MitsubaRayCaster(mesh.vertices, mesh.faces)
    plugs = HolePlugs(sm, mesh.vertices, mesh.faces, source_caster)

    def place(q):
        """Positions on the repaired mesh and the source face and barycentrics of their attributes."""
        pf, pb = spherical.locate(s, f, q, tree=tree, hint=map_rays.intersect(np.zeros_like(q), q).face)
        pos = np.einsum("kj,kjd->kd", pb, spherical.gather(v, spherical.gather(f, pf)))
        sf = source_face[pf]
        fill = sf < 0
        if fill.any():   # on a face that closes a hole: the attributes of the closest source point
            c = closest.query(pos[fill])
            pb = pb.copy()
            sf[fill], pb[fill] = c.face, c.bary
            if plugs.any:   # ... or the body that plugs the hole, where one does
                ids = np.flatnonzero(fill)
                moved, p2, f2, b2 = plugs.plug(pos[ids], pf[ids])
                ids = ids[moved]
                pos[ids], sf[ids], pb[ids] = p2, f2, b2
        return pos, sf, pb

    # the rings as near the paper's slices as coverage allows (ring_latitudes): the strongest pull
    # whose lattice leaves at most LAYOUT_SLACK more of the area uncovered than the even rings
    hit_local = hit_sphere @ rot.T @ lattice.ellipsoid.world_from_local

    slices = slice_latitudes(hit_local, np.flatnonzero(hit), lattice.rows, lattice.cols)

    def layout_at(theta, pull):
        q = unit_points(lattice.rows, lattice.cols, theta) @ lattice.ellipsoid.world_from_local.T @ rot
        placed = place(q)
        return pull, uncovered_share(mesh, lattice.replace(positions=placed[0])), q, placed

    def layout(pull):
        return layout_at(blend_latitudes(slices, lattice.rows, pull), pull)

    # the even rings, then the rings as near the paper's slices as coverage allows: the strongest pull
    # whose lattice leaves at most LAYOUT_SLACK more of the area uncovered than the even rings (two at a
    # time on two threads, the even rings and the strongest pull first: the same choice as one after the
    # other; not where a layout casts rays onto a plugging body)
    best, limit = None, None
    for tried in _in_order(layout, [0.0] + sorted(LAYOUT_PULLS, reverse=True), workers=1 if plugs.any else 2):
        if best is None:
            even, best, limit = tried, tried, _slack_limit(tried[1])
        elif tried[1] <= limit:    # the strongest that passes: the first from the top
            best = tried
            break
    # ... and the rings spaced evenly on the surface along the columns, where they leave no more
    # uncovered than that
    if settings.rings == "surface":
        tried = layout_at(surface_even_latitudes(even[3][0], blend_latitudes(None, lattice.rows, 0.0),
                                                 lattice.rows, lattice.cols), None)
        if tried[1] <= best[1]:
            best = tried
    pull, share, q, placed = best
    # the pole fans as even on the surface as on the sphere, where that mends more than it harms
    current = {"q": q, "placed": placed, "score": _cap_score(placed, lattice.faces, mesh), "share": share}
    cap_limit = _slack_limit(share)     # (as for the layout pull)

    def accept(trial):
        # (only the cap's points are placed again)
        turned = np.flatnonzero((trial != current["q"]).any(axis=1))
        tried = tuple(x.copy() for x in current["placed"])
        for a, b in zip(tried, place(trial[turned])):
            a[turned] = b
        score = _cap_score(tried, lattice.faces, mesh)
        if score[0] > current["score"][0] or score[1] >= current["score"][1]:
            return False
        tried_share = uncovered_share(mesh, lattice.replace(positions=tried[0]))
        if tried_share > cap_limit:
            return False
        current.update(q=trial, placed=tried, score=score, share=tried_share)
        return True
    q_caps, caps = even_pole_caps(q, placed[0], lattice.rows, lattice.cols, lattice.faces, accept)
    if any(c["applied"] for c in caps.values()):
        q, placed, share = q_caps, current["placed"], current["share"]
    keep = np.isin(lattice.status, (STATUS_PINNED, STATUS_DESTINATION))
    relax = None
    # the wanted density of lattice points per source face (the map's curvature weight over its area)
    gain = np.ones(len(mesh.faces))
    gain[source_face[source_face >= 0]] = (weight / np.maximum(spherical.face_areas(v, f), 1e-300))[source_face >= 0]
    density = lambda pl: gain[pl[1]]   # noqa: E731  (of placed lattice points)
    # flippers, feet: relaxed, whether or not the envelope would cover more than the map as it is (the
    # penguin's map leaves 3-6% as the lattice frame turns by half a degree and the envelope about as
    # much: relaxed only where the envelope covered as much or more, its Hausdorff distance was 1.7-3.8%,
    # 1 of 5 turns within 2%; relaxed in every turn, 1.7-2.6%, 2 of 5 within 2%, and its F-score
    # 0.988-0.996); not for
    # the area of bodies the map leaves out, which no relaxation covers (Suzanne's eyes)
    if share - sm.left_out_area_share > MAX_UNCOVERED:
        q2, placed2, relax = relax_density(q, placed, lattice.faces, place, density, ~keep,
                                           unit_points(lattice.rows, lattice.cols))
        share2 = uncovered_share(mesh, lattice.replace(positions=placed2[0]))
        relax.update(uncovered_check=[share, share2], kept=bool(share2 < RELAX_KEEP * share))
        if relax["kept"]:
            q, placed, share = q2, placed2, share2
    # triangles left facing away from the surface across horn tips and creases: move their corners
    # (where the envelope may cover more, it runs on a second thread meanwhile, and where it does, its
    # lattice is kept and the repair's is not used)
    # (not where the map covers the body it keeps and every body it leaves out plugs one of its holes:
    # the part of those that no lattice on the outer envelope reaches is inside the kept body, as
    # Suzanne's eyes; its envelope left 9.9% uncovered against the map's 3.7%, and took 1.4 s in all
    # instead of 0.73)
    envelope_skipped = None
    tries_envelope = share > MAX_UNCOVERED and envelope_share is not None
    if tries_envelope and plugs.any and plugs.every_body_plugs(mesh.welded[1]):
        kept_share = uncovered_share(mesh, lattice.replace(positions=placed[0]), faces=~plugs.left_out)
        if kept_share <= MAX_UNCOVERED:
            envelope_skipped = {"kept_body_uncovered_check": kept_share, "plugged_holes": plugs.count}
            tries_envelope = False
    if tries_envelope:
        envelope_share.start()
    repaired, mend, qr = _repair(q, placed, lattice, place, closest, mesh, ~keep, density)
    if tries_envelope and envelope_share() < share:    # the envelope's lattice is kept: the map's as placed
        repaired, mend = tuple(x.copy() for x in placed), None
    misfit = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", hit_sphere @ rot.T, directions[hit]), -1, 1)))
    stats = {"method": f"spherical map ({start}), turned to the stage-1 hits",
             "map": "progressive embedding" if why is not None else "conformal map",
             "iterations": int(eq["iterations"]), "density_spread": eq["density_spread"],
             "layout": "even on the surface" if pull is None else f"pulled {pull:g} toward the paper's slices",
             "layout_pull": pull, "pole_caps": caps, "uncovered_check": share, "flip_repair": mend, "relax": relax,
             "stage1_misfit_deg": {"mean": float(misfit.mean()), "p95": float(np.percentile(misfit, 95))},
             "repairs": list(sm.notes) + ([f"{plugs.count} holes plugged by the bodies left out (eyes in their "
                                           "sockets): the lattice follows those bodies there"] if plugs.any else []),
             "left_out_area_share": sm.left_out_area_share, "envelope_skipped": envelope_skipped,
             "map_ms": (t_map - t0) * 1e3, "time_ms": (time.perf_counter() - t0) * 1e3}

    def finish():
        t1 = time.perf_counter()
        positions, face, bary = repaired
        if mend is not None:
            arcs = CreaseArcs(s, sm, len(mesh.faces), CREASE_DEG)
            positions, face, bary = _finishing_rounds(qr, repaired, mend, lattice, place, closest, mesh, ~keep, arcs)
        status = np.full(lattice.n_points, STATUS_REFINED, dtype=np.int8)
        if keep.any():     # (the arrays are the rounds' own, or copies)
            positions[keep], face[keep], bary[keep] = lattice.positions[keep], lattice.face[keep], lattice.bary[keep]
            status[keep] = lattice.status[keep]
        at = attributes_at(mesh, face, bary, settings.vertex_average)
        out = lattice.replace(positions=positions, normals=at.normals, colors=at.colors, uv=at.uv, status=status,
                              color_case=at.case, face=face, bary=bary, material=at.material)
        stats["time_ms"] += (time.perf_counter() - t1) * 1e3
        return out, stats

    so_far = repaired[0].copy()
    so_far[keep] = lattice.positions[keep]
    return _MapFit(so_far, stats, finish), None


def _in_order(fn, args: list, workers: int = 2):
    """``fn(a)`` for each of ``args``, yielded in order, computed up to ``workers`` at a time on threads
    (NumPy and SciPy release the GIL in their loops); the one after a stop is computed for nothing."""
    from concurrent.futures import ThreadPoolExecutor

    if workers <= 1:
        yield from map(fn, args)
        return
    pool = ThreadPoolExecutor(workers)
    try:
        pending = [pool.submit(fn, a) for a in args[:workers]]
        for i in range(len(args)):
            if i + workers < len(args):
                pending.append(pool.submit(fn, args[i + workers]))
            yield pending.pop(0).result()
    finally:    # (a stop does not wait for the one running ahead)
        pool.shutdown(wait=False, cancel_futures=True)


def _cap_score(placed: tuple, faces: np.ndarray, mesh) -> tuple[int, int]:
    """What a pole cap's correction may not make worse and must make better: the lattice triangles
    facing away from one of their corners' source faces (the flip repair's risk test), and those with
    an angle under its ``MIN_ANGLE_DEG``."""
    pos, sface = placed[0], placed[1]
    away = (corner_cosines(spherical.gather(pos, faces), spherical.gather(sface, faces), mesh.face_normals()) < 0).any(axis=1)
    return int(away.sum()), int((min_angles(pos, faces) < MIN_ANGLE_DEG).sum())


#: where the flip repair leaves flipped triangles, the lattice is relaxed within this many grid rings of
#: them, and repaired again (kept if fewer are left) ...
LOCAL_RELAX_RINGS = 8
#: ... or fewer, the most whose region holds at most this share of the lattice's points: relaxing more
#: of it would move the layout the models share (the triceratops' legs at 8 rings: 42%; with fewer
#: rings its flipped triangles go 55 -> 46, penguin's pole fan 8 -> 7); none where one ring holds more
LOCAL_RELAX_MAX_SHARE = 0.1
#: relaxation steps of that local relaxation
LOCAL_RELAX_ITERATIONS = 10
#: passes of the flip repair's alignment round (:func:`morph.flip_repair.repair_flips`, ``align=True``)
ALIGN_PASSES = 4
#: creases sharper than this (degrees between the faces' normals) take lattice points onto them, in this
#: many passes of the flip repair's crease round (:mod:`morph.creases`). Each pass mends about as much as
#: the one before (triangles off their facets by more than 5 degrees after 1, 2, 3, 4 passes: Triceratops
#: 6726 -> 5875, 4818, 4172, 3846; LeePerrySmith 12009 -> 11756, 11279, 11055, 10942), so no stall rule
#: shortens it; without the round, normals LeePerrySmith 6.08 -> 7.00 degrees, spot 5.67 -> 7.27,
#: Suzanne 6.50 -> 8.23 (over the star tier's 8), Triceratops 6.76 -> 10.27, for 190-440 ms a fit.
#: Its own count (the deviation summed, ``"counts"`` in its stats) falls by 4-12% in the 4th pass, 2-10%
#: in the 5th and 1-10% in the 6th. 6 passes: normals Male_Casual 12.06 -> 11.89 (under the 12 of its
#: tier), the Vase 2.73 -> 2.34, Suzanne 6.50 -> 6.23, Triceratops 6.76 -> 6.57; but the round took 50-90
#: ms more (median of 3), Duck's refinement 883 -> 1011 ms and Suzanne's 936 -> 1025, past the issue's
#: 1 s, so not kept. No stop on the count's gain picks Male_Casual out: its 5th pass gains 1.9%, Duck's 5%.
#: 20 degrees instead of 10 (the smooth models' tessellation edges mostly left out) halves the round on
#: smooth models (Duck 355 -> 171 ms, spot 316 -> 216, Suzanne 275 -> 196; one run each) at normals Duck
#: 3.93 -> 4.48, spot 5.67 -> 6.22, LeePerrySmith 6.08 -> 6.47, Suzanne 6.50 -> 6.93, Male_Casual 12.06 ->
#: 12.05; but a faceted sphere whose edges turn by 12-31 degrees keeps half of them straddled (its test
#: fails), so not kept; 15 degrees: Duck 283 ms, normals 4.28, Male_Casual 12.00
CREASE_DEG = 10.0
CREASE_PASSES = 4


def _repair(q, placed, lattice: Lattice, place, closest, mesh, movable, density) -> tuple[tuple, dict, np.ndarray]:
    """The flip repair (:mod:`morph.flip_repair`) of the lattice at directions ``q`` (placed: ``placed``);
    where it leaves a few flipped triangles, the lattice relaxed around them (``LOCAL_RELAX_*``,
    :mod:`morph.lattice_relax` with ``density``) and repaired again, kept if fewer are left (blub's two
    on its tail, where the map left triangles of 7% of the diagonal: 2 -> 0). Returns the placement, the
    repair's stats, with ``"local_relax"``: what the local step did (None where none was left), and the
    directions; :func:`_finishing_rounds` goes on from them."""
    faces = lattice.faces
    qr = q.copy()
    flipped = flipped_faces(placed, faces, closest, mesh)     # (kept up to date by the repair)
    out, mend = repair_flips(qr, placed, faces, place, closest, mesh, movable, flipped=flipped)
    mend["local_relax"] = None
    if mend["flipped_after"]:
        out, mend, qr = _relax_around_flips(qr, out, mend, lattice, place, closest, mesh, movable, density, flipped)
    return out, mend, qr


def _finishing_rounds(qr, placed, mend: dict, lattice: Lattice, place, closest, mesh, movable, creases=None) -> tuple:
    """After :func:`_repair` (its directions ``qr``, moved in place, its placement ``placed`` and stats
    ``mend``): the repair's alignment round (``ALIGN_PASSES``), then the crease round (``CREASE_PASSES``,
    where ``creases``, the map's :class:`morph.creases.CreaseArcs`, has any). Returns the placement;
    ``mend`` gains ``"align"`` and ``"creases"``: the rounds' stats and times, and ``"sphere_folds"``:
    lattice faces folded on the sphere (0)."""
    faces, diagonal = lattice.faces, frame_diagonal(mesh, lattice)
    t0 = time.perf_counter()
    out, mend["align"] = repair_flips(qr, placed, faces, place, closest, mesh, movable, passes=ALIGN_PASSES, align=True,
                                      diagonal=diagonal)
    mend["align"]["time_ms"] = (time.perf_counter() - t0) * 1e3
    if creases is not None and creases.count:
        t0 = time.perf_counter()
        out, mend["creases"] = repair_flips(qr, out, faces, place, closest, mesh, movable, passes=CREASE_PASSES,
                                            diagonal=diagonal, creases=creases)
        mend["creases"]["time_ms"] = (time.perf_counter() - t0) * 1e3
    # (the grid must not fold on the sphere: every round keeps it so)
    mend["sphere_folds"] = int(spherical.sphere_flips(qr, faces).sum())
    return out


def _relax_around_flips(qr, out, mend, lattice: Lattice, place, closest, mesh, movable, density, flipped):
    """:func:`_repair`'s local step: ``(placement, stats, directions)``, the relaxed ones where kept;
    ``flipped``: :func:`flipped_faces` of ``out``. The repair after the relaxation gives up before its
    thin round where its flipped-only round leaves no fewer flipped than before (``give_up_at``): the
    relaxation is then not kept (blub, Male_Casual: the thin round not run took 120-570 ms a fit on a
    contended host; the same 16 lattices, md5)."""
    faces = lattice.faces
    region = np.zeros(len(qr), dtype=bool)
    region[faces[flipped].ravel()] = True
    adj = spherical.adjacency(faces, len(qr))
    # the widest of 1..LOCAL_RELAX_RINGS rings around them that holds at most LOCAL_RELAX_MAX_SHARE
    rings = 0
    while rings < LOCAL_RELAX_RINGS:
        wider = spherical.dilate(adj, region, 1)
        if rings and wider.mean() > LOCAL_RELAX_MAX_SHARE:
            break
        region, rings = wider, rings + 1
    share = float(region.mean())
    mend["local_relax"] = {"points_share": share, "rings": rings, "kept": False}
    if share > LOCAL_RELAX_MAX_SHARE:
        return out, mend, qr
    q2, placed2, _ = relax_density(qr, out, faces, place, density, region & movable,
                                   unit_points(lattice.rows, lattice.cols), iterations=LOCAL_RELAX_ITERATIONS)
    # (the flip test again only where the relaxation moved a corner)
    flipped2 = flipped.copy()
    moved = (q2 != qr).any(axis=1) | (placed2[0] != out[0]).any(axis=1) | (placed2[1] != out[1])
    near = faces_touching(faces, moved, len(qr))
    flipped2[near] = flipped_faces(placed2, faces, closest, mesh, near)
    out2, mend2 = repair_flips(q2, placed2, faces, place, closest, mesh, movable, flipped=flipped2,
                               give_up_at=mend["flipped_after"])
    if mend2["flipped_after"] >= mend["flipped_after"]:
        return out, mend, qr
    mend2["local_relax"] = {"points_share": share, "rings": rings, "kept": True, "flipped_before": mend["flipped_after"]}
    mend2["flipped_before"], mend2["thin_before"] = mend["flipped_before"], mend["thin_before"]
    return out2, mend2, q2


#: a source with fewer faces than one per this many lattice points is coarse for the map's equalisation
#: (a control mesh: the odedstein penguin's 398 faces for 8192 points); Triceratops' 1334 and Suzanne's
#: 3936 are not (split, Triceratops' map covered no more, Suzanne's took a flipped triangle)
COARSE_POINTS_PER_FACE = 8


def _refine_split(mesh, lattice: Lattice, settings, fit: _MapFit, envelope_share) -> _MapFit:
    """Where the map of a coarse source (more than ``COARSE_POINTS_PER_FACE`` lattice points per face)
    leaves more than ``MAX_UNCOVERED`` uncovered, besides the bodies it left out (the bucket's handle:
    no split can cover that): the spherical refinement again on the source split
    1-to-4 until there are two points per face or fewer (:mod:`morph.source_split`), kept where it
    leaves at most ``RELAX_KEEP`` of the uncovered share; its points' faces and barycentrics are turned
    back into the source's, and the attributes read there. Otherwise ``fit`` as it was (its rounds not run yet)."""
    stats = fit.stats
    if (len(mesh.faces) * COARSE_POINTS_PER_FACE > lattice.n_points
            or stats["uncovered_check"] - stats["left_out_area_share"] <= MAX_UNCOVERED):   # (bodies left out)
        return fit
    levels = split_levels(len(mesh.faces), lattice.n_points)
    split = split_source(mesh, levels)
    sm, _ = sphere_mesh(*split.mesh.welded)
    if sm is None:
        return fit
    face, bary = to_child(split, lattice.face, lattice.bary)
    fine, fine_stats = refine_spherical(split.mesh, lattice.replace(face=face, bary=bary), settings, sm,
                                        envelope_share=envelope_share)
    if fine is None:
        stats["split_uncovered_check"] = None
        return fit
    # (measured on the source's own samples, as the map's was)
    share = uncovered_share(mesh, fine)
    if share >= RELAX_KEEP * stats["uncovered_check"]:
        stats["split_uncovered_check"] = share
        return fit
    face, bary = to_parent(split, fine.face, fine.bary)
    at = attributes_at(mesh, face, bary, settings.vertex_average)     # (every refined point has a face)
    fine = fine.replace(face=face, bary=bary, normals=at.normals, colors=at.colors, uv=at.uv, color_case=at.case,
                        material=at.material)
    fine_stats["uncovered_check"] = share
    fine_stats["repairs"] = list(fine_stats["repairs"]) + [
        f"the map was made on the source split 1-to-4 {levels} time(s) ({len(mesh.faces)} faces are few for "
        f"{lattice.n_points} lattice points; on the source itself it left {100 * stats['uncovered_check']:.0f}% "
        "uncovered)"]
    fine_stats["split"] = {"levels": levels, "faces": len(split.mesh.faces), "uncovered_unsplit": stats["uncovered_check"],
                           "time_ms": fine_stats["time_ms"]}
    fine_stats["time_ms"] += stats["time_ms"]
    return _MapFit.finished(fine, fine_stats)


def _flipped_left(stats: dict) -> int | None:
    """The flipped triangles a spherical refinement's repair left (None where its lattice is not used)."""
    mend = stats.get("flip_repair")
    return None if mend is None else int(mend["flipped_after"])


#: the share of lattice triangles with a minimum angle of at least ``MIN_ANGLE_DEG`` a fit should keep
#: (the refinement issue's 99%)
MIN_ANGLE_SHARE = 0.99


def _second_try_from_embedding(mesh, lattice: Lattice, settings, sm: SphereMesh, closest, envelope_share, caster,
                               fit: _MapFit) -> _MapFit:
    """Where the conformal map's lattice (``fit``, before its finishing rounds: :class:`_MapFit`) is left
    with flipped triangles, or leaves a source sample farther than :func:`far_limit` from it
    (:func:`farthest_sample`, on the bodies the map keeps), or more than ``1 - MIN_ANGLE_SHARE`` of its
    triangles with an angle under ``MIN_ANGLE_DEG``, the refinement again from the progressive
    embedding (:mod:`morph.sphere_embed`). Its lattice is kept where it leaves fewer flipped triangles,
    or as many and its farthest sample nearer (where that was too far), or fewer thin ones (where those
    were too many), and at most ``MAX_UNCOVERED`` uncovered (or no more than
    the conformal one, where that left more), its farthest sample no farther than the conformal one's
    or that limit: a flipped triangle shows in a render, a lattice a little farther off than 0.5% of the
    diagonal over 1% more of the area does not (blub: 0.2 -> 1.4% uncovered, F-score 0.993 -> 0.988).
    The two are compared before their rounds, which run on the one kept only.

    The embedding spreads the map over thin parts by their stretch, where the density flow stalls on
    their tiny triangles. Over 5 turns of the lattice frame: blub (fins and tail) 3-5 flipped -> 0 in
    every turn, its normals 6.1 -> 4.6 degrees; the Vase and fuze 0 in every turn (1 in one and in two
    turns before); LeePerrySmith 0 in 4 of 5 (3 before); the penguin 8-16 -> 8-11. It takes 1.2-2.4
    times as long as the conformal map (blub, Duck, spot, LeePerrySmith), so it is the second choice,
    not the first. ``"embedding_tried"`` in the stats says what it left where it was not kept,
    ``"conformal_tried"`` what the conformal map's lattice left where it was. Not where the map was made
    on the split source (:func:`_refine_split`: a coarse source, whose repair counted on the split one)."""
    stats = fit.stats
    left = _flipped_left(stats)
    if left is None or stats.get("map") != "conformal map" or "split" in stats:
        return fit
    kept_body = ~sm.left_out_mask(len(mesh.faces))

    def farthest(f: _MapFit) -> float:
        return farthest_sample(mesh, lattice.replace(positions=f.positions), faces=kept_body)
    far, limit = farthest(fit), far_limit(lattice)
    thin_limit = (1 - MIN_ANGLE_SHARE) * len(lattice.faces)
    thin = stats["flip_repair"]["thin_after"]
    if not left and far <= limit and thin <= thin_limit:
        return fit
    why = (f"the conformal map's lattice kept {left} flipped triangle{'s' if left != 1 else ''}" if left else
           f"the conformal map's lattice is {100 * far:.1f}% of the diagonal from a part of the source"
           if far > limit else f"the conformal map's lattice kept {thin} triangles under {MIN_ANGLE_DEG:g} degrees")
    other, why_not = _map_fit(mesh, lattice, settings, sm, closest, envelope_share, caster, embedding=why)
    mine = {"flipped": left, "farthest_sample": far, "uncovered_check": stats["uncovered_check"], "thin": thin}
    if other is None:
        stats["embedding_tried"] = why_not
        return fit
    tried = {"flipped": _flipped_left(other.stats), "farthest_sample": farthest(other),
             "uncovered_check": other.stats["uncovered_check"]}
    if tried["flipped"] is not None:
        tried["thin"] = other.stats["flip_repair"]["thin_after"]
    better = tried["flipped"] is not None and (
        tried["flipped"] < left or (tried["flipped"] == left and (
            (far > limit and tried["farthest_sample"] < far)
            or (far <= limit and thin > thin_limit and tried["thin"] < thin))))
    if (better and tried["uncovered_check"] <= max(stats["uncovered_check"], MAX_UNCOVERED)
            and tried["farthest_sample"] <= max(far, limit)):
        other.stats["conformal_tried"] = mine
        return other
    stats["embedding_tried"] = tried
    return fit


class _Envelope:
    """The envelope refinement of :func:`refine` and its uncovered share, run once where it is needed:
    ``result()`` waits for ``(lattice, stats)``; calling it gives the share; ``start()`` runs it on a
    second thread meanwhile (it casts no rays and shares only read-only data)."""

    def __init__(self, mesh, lattice, settings, closest):
        self.args, self.future = (mesh, lattice, settings, closest), None

    def _run(self):
        mesh, lattice, settings, closest = self.args
        other, other_stats = refine_envelope(mesh, lattice, settings, closest)
        other_stats["uncovered_check"] = uncovered_share(mesh, other)
        return other, other_stats

    def start(self):
        from concurrent.futures import ThreadPoolExecutor

        if self.future is None:
            pool = ThreadPoolExecutor(1)
            self.future = pool.submit(self._run)
            pool.shutdown(wait=False)     # (the thread ends with its one task)

    def result(self):
        self.start()
        return self.future.result()

    def __call__(self) -> float:
        return self.result()[1]["uncovered_check"]


def refine(mesh, lattice: Lattice, settings, closest: ClosestPointIndex | None = None,
           caster=None) -> tuple[Lattice, dict]:
    """Refine ``lattice`` onto ``mesh`` (module doc); returns ``(new lattice, stats dict)``. ``caster``: the
    fit's ray caster over ``mesh``, if it has one (used where a left-out body plugs a hole).

    ``refine_method = "auto"``: the spherical map where the source can be made one closed genus-0 body,
    started from the conformal map, or from the progressive embedding where the conformal map is
    unusable; where the spherical map leaves more than ``MAX_UNCOVERED`` of the area uncovered, the
    envelope refinement is run too; where it covers more, the map's lattice is first relaxed
    (:mod:`morph.lattice_relax`), and the one covering more is kept. Not where the map leaves at most
    ``MAX_UNCOVERED`` of the body it keeps uncovered and every body it leaves out plugs one of its holes
    (:meth:`morph.hole_plugs.HolePlugs.every_body_plugs`: eyes in their sockets, whose hidden part no
    lattice on the outer envelope reaches either; ``"envelope_skipped"`` in the stats says so).
    """
    method = settings.refine_method
    envelope = _Envelope(mesh, lattice, settings, closest)
    envelope_fit = envelope.result
    # the relaxation moves the lattice off the layout shared across models, so it is the last resort:
    # only where the map leaves more than MAX_UNCOVERED uncovered (then the envelope is measured too)
    envelope_share = None if method == "spherical" else envelope
    fitted, stats = None, "refine_method = 'envelope'"     # (a _MapFit: its rounds run once it is kept)
    if method != "envelope":
        sm, stats = sphere_mesh(*mesh.welded)
        if sm is not None:
            fitted, stats = _map_fit(mesh, lattice, settings, sm, closest, envelope_share, caster)
            if fitted is not None:
                if fitted.stats["uncovered_check"] > MAX_UNCOVERED:
                    fitted = _refine_split(mesh, lattice, settings, fitted, envelope_share)
                fitted = _second_try_from_embedding(mesh, lattice, settings, sm, closest, envelope_share, caster,
                                                    fitted)
                stats = fitted.stats
        if fitted is None and method == "spherical":
            raise MorphInputError(f"{mesh.path}: fit.refine_method = 'spherical' is not possible: {stats}")
    if fitted is not None:
        if method == "spherical" or stats["uncovered_check"] <= MAX_UNCOVERED or stats.get("envelope_skipped"):
            return fitted.finish()
        other, other_stats = envelope_fit()
        if other_stats["uncovered_check"] >= stats["uncovered_check"]:
            stats["envelope_uncovered_check"] = other_stats["uncovered_check"]
            return fitted.finish()
        why = f"the spherical map left {100 * stats['uncovered_check']:.1f}% of the area uncovered"
        return other, {**other_stats, "why_not_spherical": why}
    out, other_stats = refine_envelope(mesh, lattice, settings, closest)
    return out, {**other_stats, "why_not_spherical": stats}
