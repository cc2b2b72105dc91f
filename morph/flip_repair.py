"""Mending the lattice triangles a spherical-map fit leaves lying on their back, then its thin ones.

The lattice's grid cannot fold on the sphere and the map is one-to-one, so a fitted lattice has no fold
in the map's sense; but a big lattice triangle whose corners land on different sides of a horn tip, an
ear rim or a crease can still face away from the surface it stands for (its normal against the
source's at the closest point of its centre: the fit report's "flipped" count). The equalisation
packs points closer there (curvature weight), yet not always enough. And where the map is sheared
(density equalisation is not conformal), triangles get a minimum angle under the report's 2 degrees.

:func:`repair_flips` moves only corners of such triangles, and only on the sphere: 16 candidate
directions around each corner (rings of a fifth and two fifths of the local grid spacing, and the mean
of its grid neighbours; once those stop lowering the count, rings of 0.7 and 1 spacing) are placed on
the source through the map, and a corner takes the candidate that leaves the fewest of its own
triangles flipped, then the fewest with a minimum angle below 2 degrees, then the smallest sum of
shortfall and move: each triangle's cosine with the source below 0.3 counts in proportion, so a
triangle that no single move unflips is turned nearer to the surface pass after pass, until a move
unflips it. The first passes take the corners of flipped triangles (LeePerrySmith 1, spot 1, blub 9
-> 0, 0, 2 with the shortfall term; Triceratops 102 -> 58), the next ones those of thin triangles too
(blub's triangles under 2 degrees 340 -> 138, Triceratops' 448 -> 208; what is left is mostly in the
two pole fans, where each ring point shares two of the fan's 2.8-degree angles and only a twist of the
whole cap would even them out).

A candidate's triangle counts as flipped if its normal is against the source's face normal at the
closest point of its centre, against the other face where that point lies on an edge, or against the
source's smooth normal there: a strict test, with no jump where two faces are equally close, so that a
rotated copy of the source takes the same moves (tested where the triangle is flipped now or its normal
is not clearly with the source faces its corners lie on); its shortfall, where that point lies on an
edge, takes the face of the two with the lower index (any pick by distance differs in a rotated copy:
spot's lattices differed by 6e-4 of the diagonal, now 1e-7). Moves that would fold the grid on the sphere
are not candidates, and in one pass no two neighbours move, so every pass is a valid lattice; a corner
is scored again only once it or a neighbour has moved. Every point stays exactly on the source (it is
placed through the map), so attributes follow by the fit's rules.

``repair_flips(..., align=True)``, run last (:func:`morph.refine._repair`), is the **alignment round**:
the corners of triangles turned more than 30 degrees from every one of their corners' source faces
(``ALIGN_COS``; spot's fans across its neck, the leg joins and the horns) take, among 8 directions a
third of a grid spacing away, the move that lowers that shortfall and the distance of the triangles'
centres from their corners' source planes (``SAG_WEIGHT``), scored without closest-point queries (a
triangle risks a flip where its normal is against one of its corners' faces). The flat face normals,
and the best of the three, are what make it leave alone a triangle across a sharp crease (the Vase's
octagon edges), which no move can straighten (spot's normals 8.3 -> 7.1 degrees, the Vase's 5.1 -> 4.8;
with the mean smooth normal as the target the Vase's got worse, 5.4). Every triangle it moved is then checked by the report's own tests: a move is
undone where it left a triangle flipped or thin that was not, or its centre farther than 0.5% of the
diagonal from the source where it was nearer (LeePerrySmith's Hausdorff otherwise 1.3 -> 2.5%), or
folded on the sphere (where a corner went back beside a neighbour that kept its move).

``repair_flips(..., creases=arcs)``, run after it, is the **crease round**, the same with other
candidates and another score: the corners of triangles that deviate from the facets their corners lie
on (:func:`_crease_deviation`: 0 for a triangle within one facet, a corner on an edge counting for both
of its faces) try the nearest points of the crease arcs around them (:mod:`morph.creases`; at most
three quarters of a grid spacing away), scored by that deviation. A faceted model's triangles then each
lie in one facet (the Vase's octagon edges: 3860 -> 1685 triangles off by more than 5 degrees, normals
4.8 -> 2.9 degrees; a box 1.35 -> 0.25), and on smooth models the coarse tessellation's edges count too
(spot 7.1 -> 5.5). The same check by the report's tests ends it.
"""

from __future__ import annotations

import numpy as np

from .report import least_angles, min_angles
from .spherical import (corner_max, corner_min, corner_sum, cross, csr_rows, dot_as_einsum, face_across, gather, row_norm,
                        sorted_unique, sphere_flips, sphere_flips_of)


#: candidate rings around a corner, in units of its mean distance to its grid neighbours on the sphere
RINGS = (0.2, 0.4)
#: the rings tried once the near ones leave nothing to mend (stubborn corners only)
WIDE_RINGS = (0.7, 1.0)
#: candidate directions per ring
DIRECTIONS = 16
#: a lattice triangle's minimum angle below this counts against a candidate (the report's 2-degree rule)
MIN_ANGLE_DEG = 2.0
#: a minimum angle below this is degenerate (the report's rule)
DEGENERATE_DEG = 1e-3
#: faces whose normal has a cosine below this with a corner's source face get the exact flip test
#: (the others the nearest sites' triangles only). That can miss a flip where two sheets of the source
#: face each other closer than the nearest sites tell apart: LeePerrySmith with its frame turned by half a
#: degree about y keeps one flipped triangle whose centre is 0.0237% of the diagonal from a sheet facing
#: away and 0.0241% from the one it lies on (1 of 45 fits of ``bench_refine_spread``); proving every cheap
#: answer (the 4th site beyond the distance and site radius, else exact) took 50-80 ms per full test of
#: 16k faces (82-91% unproven at k = 4), so not kept
SUSPECT_COS = 0.9
#: a triangle's cosine (its normal against the source's, the smaller of the two tests) below this
#: counts against a candidate in proportion, so a corner can move a flipped triangle toward unflipping
#: where no single move unflips it
DEFICIT_COS = 0.3
#: weight of that shortfall, against a move's length in grid spacings (a flipped triangle weighs 1e4)
DEFICIT_WEIGHT = 30.0
#: the least gain in score a move must bring (a grid spacing's move for a shortfall of 1/30 in cosine)
MIN_GAIN = 0.5
#: passes without fewer flipped triangles before the wide rings are tried, or the repair stops
STALE = 3
#: the alignment round takes the corners of triangles whose normal has a cosine below this with each of
#: their corners' source faces (30 degrees off, :func:`_alignment`) ...
ALIGN_COS = 0.87
#: ... and weighs their shortfall so, against a move's length in grid spacings
ALIGN_WEIGHT = 30.0
#: ... and a candidate triangle's centre's distance from its corners' source planes, per % of the diagonal
SAG_WEIGHT = 100.0
#: the alignment round may not leave a triangle's centre farther than this from the source (% of the
#: diagonal) where it was nearer
FAR_PCT = 0.5
#: the alignment round's candidates: 8 directions on one ring (in grid spacings), and the neighbours' mean
ALIGN_RINGS = (0.3,)
ALIGN_DIRECTIONS = 8
#: the crease round takes the corners of triangles whose :func:`_crease_deviation` exceeds this ...
CREASE_DEVIATION = 1.0 - np.cos(np.radians(5.0))
#: ... and tries the nearest points of this many crease arcs around each, within this many grid spacings
CREASE_SNAPS = 2
CREASE_REACH = 0.75
#: ... weighing the triangles' deviation so, against a move's length in grid spacings
CREASE_WEIGHT = 30.0
#: a corner whose barycentric is at most this lies on the edge opposite it
EDGE_BARY = 1e-9
#: corners scored at once (bounds the memory of the closest-point queries). The chunks of a pass are
#: scored against the same lattice, but scoring them on two threads gained nothing (paired per-fit time
#: 1.00-1.06 of one thread on five meshes, the same moves): the scoring is many small NumPy calls, held
#: by the GIL
CHUNK = 256
#: the candidates of the lowest bounds the flip test is made for first (:func:`_score`)
TESTED_FIRST = 4


def _normals(t: np.ndarray) -> np.ndarray:
    """Unit normals of triangles ``t (..., 3, 3)``."""
    n = cross(t[..., 1, :] - t[..., 0, :], t[..., 2, :] - t[..., 0, :])
    return n / np.maximum(row_norm(n), 1e-300)[..., None]


def _flipped(points: np.ndarray, source_face: np.ndarray, faces: np.ndarray, which: np.ndarray, closest,
             source_normals: np.ndarray, normals_at) -> np.ndarray:
    """The report's test on the faces ``which``: a normal against the source's at the closest point of
    the face's centre (``normals_at(face, bary)``: :meth:`morph.mesh_io.SourceMesh.normals_at`, the
    pseudo-normal on an edge). Faces whose normal is clearly with the source faces their corners lie on
    (cosine at least ``SUSPECT_COS`` with ``source_normals`` for all of them) get the nearest sites'
    triangles only (cheap where the source's triangles are large), and the exact query only where
    those say flipped; the others the exact query."""
    corners = gather(faces, which)
    t = gather(points, corners)
    nrm = _normals(t)
    centre = corner_sum(t) / 3
    agree = corner_min(dot_as_einsum(nrm[:, None, :], gather(source_normals, gather(source_face, corners))))
    c = closest.query(centre, k=4, exact=False)
    face, bary = c.face, c.bary
    exact = np.flatnonzero((agree < SUSPECT_COS) | (np.einsum("ij,ij->i", nrm, normals_at(face, bary)) < 0))
    if len(exact):
        e = closest.query(centre[exact])
        face[exact], bary[exact] = e.face, e.bary
    return np.einsum("ij,ij->i", nrm, normals_at(face, bary)) < 0


def _flipped_exact(points, faces, which, closest, normals_at) -> tuple[np.ndarray, np.ndarray]:
    """The report's test itself on the faces ``which``: a normal against the source's normal
    (``normals_at``, as in :func:`_flipped`) at the closest point of the face's centre (exact query);
    and the centre's distance from the source."""
    t = gather(points, gather(faces, which))
    c = closest.query(corner_sum(t) / 3)
    return np.einsum("ij,ij->i", _normals(t), normals_at(c.face, c.bary)) < 0, c.distance


def flipped_faces(placed: tuple, faces: np.ndarray, closest, mesh, which: np.ndarray | None = None) -> np.ndarray:
    """The faces of a lattice placed on the source ``mesh`` (``placed``: positions, source face,
    barycentrics) that the repair counts as flipped (the report's test), of all faces or of those
    ``which`` (indices; each face's answer is its own, whatever else is asked with it)."""
    which = np.arange(len(faces)) if which is None else which
    return _flipped(placed[0], placed[1], faces, which, closest, mesh.face_normals(), mesh.normals_at)


def _grid_spacing(verts, q, adj) -> np.ndarray:
    """The mean distance on the sphere ``(v,)`` of the points ``verts`` from their grid neighbours."""
    count, nbrs = csr_rows(adj, verts)
    owner = np.repeat(np.arange(len(verts)), count)
    return np.bincount(owner, weights=row_norm(gather(q, nbrs) - gather(q, verts[owner])),
                       minlength=len(verts)) / np.maximum(count, 1)


def _candidates(verts, q, pos, sface, sbary, faces, incidence, adj, place, rings, directions=None, given=None,
                placed=None, current=True):
    """Candidates ``(v, c, 3)`` on the sphere for the corners ``verts`` (no move, the grid neighbours'
    mean, rings in the tangent plane; or no move and the directions ``given (v, c - 1, 3)``), their
    placement, each corner's move in grid spacings ``(v, c)``, and their incident triangles with the
    corner moved to each candidate: ``slot (pairs,)`` (which corner), the triangles ``tri (pairs, 3)``,
    and per candidate ``(c, pairs, 3, ...)`` the corners' positions, source faces and barycentrics; last,
    whether each candidate triangle folds the grid on the sphere ``(c, pairs)`` (a candidate with one
    that does is not placed: it keeps the corner's placement). ``placed``, with
    ``given``: the given candidates' placements, per lattice point ``(known (n, c - 1), positions, source
    faces, barycentrics)``, used where ``known``; none of the given candidates is placed through the map,
    those not known keep the corner's placement (the crease round's snaps come placed from their arcs,
    :meth:`morph.creases.CreaseArcs.project`: its rounds took 0.83-0.93 of the time they took placing them
    through the map, Triceratops, spot, LeePerrySmith, Duck, paired in one process; the others are its
    padding, the corner itself). ``current=False`` (with ``given``): the given candidates only, without the
    corner where it is (the caller has its triangles' figures)."""
    spacing = _grid_spacing(verts, q, adj)
    qv = gather(q, verts)
    if given is None:
        # (the rows sliced once; the neighbour counts from the row pointers: the same sums and counts)
        nb_mean = np.asarray(adj[verts] @ q) / np.maximum(np.diff(adj.indptr)[verts], 1)[:, None]
        # the tangent frame from the grid (toward the first neighbour): turns with the source
        first = gather(q, adj.indices[adj.indptr[verts]]) - qv
        t1 = first - np.einsum("ij,ij->i", first, qv)[:, None] * qv
        t1 /= np.maximum(row_norm(t1), 1e-300)[:, None]
        t2 = cross(qv, t1)
        cands = [qv, nb_mean]
        directions = directions or DIRECTIONS
        for r in rings:
            for k in range(directions):
                a = 2 * np.pi * k / directions
                cands.append(qv + (r * spacing)[:, None] * (np.cos(a) * t1 + np.sin(a) * t2))
        cands = np.stack(cands, axis=1)                                  # (v, c, 3)
    else:
        cands = np.concatenate([qv[:, None], given], axis=1) if current else given.copy()
    cands /= row_norm(cands)[..., None]
    nv, nc = cands.shape[:2]
    # every (corner, incident triangle) pair, with the corner moved to each candidate
    count, around = csr_rows(incidence, verts)
    slot = np.repeat(np.arange(nv), count)                            # (pairs,)
    tri = gather(faces, around)                                       # (pairs, 3)
    rows, cols = np.nonzero(tri == verts[slot][:, None])
    # per candidate, each triangle's corners: its own, or the candidate's for the corner that moves
    # (row ``n + corner * nc + candidate`` of the current values followed by the candidates')
    which = np.broadcast_to(tri, (nc,) + tri.shape).copy()
    which[:, rows, cols] = len(q) + (slot[rows][None, :] * nc + np.arange(nc)[:, None])

    def moved(current, candidate):
        return gather(np.concatenate([current, candidate.reshape((nv * nc,) + current.shape[1:])]), which)

    ts = moved(q, cands)
    fold = sphere_flips_of(ts)
    # only the candidates that move and fold no triangle on the sphere are placed (the others keep the
    # corner's placement: no move, or a candidate that scores inf whatever it is)
    go = ~(_per(slot, nv, fold) > 0)
    from_c = 1 if current else 0         # (the first candidate that can move)
    go[:, :from_c] = False
    cpos = np.repeat(gather(pos, verts)[:, None], nc, axis=1)
    cface = np.repeat(sface[verts][:, None], nc, axis=1)
    cbary = np.repeat(gather(sbary, verts)[:, None], nc, axis=1)
    if placed is not None:     # the given candidates come placed
        known, kpos, kface, kbary = placed
        hr, hc = np.nonzero(go[:, from_c:] & known[verts])
        cpos[hr, hc + from_c], cface[hr, hc + from_c], cbary[hr, hc + from_c] = (x[verts[hr], hc] for x in (kpos, kface, kbary))
        # (the others keep the corner's placement: the crease round's padding, the corner itself where
        # fewer arcs are near, is no move; placing it again took 16-20 calls of the map a fit)
        go[:] = False
    if go.any():
        cpos[go], cface[go], cbary[go] = place(cands[go])
    cface, cbary = cface.ravel(), cbary.reshape(-1, 3)
    move = row_norm(cands - qv[:, None, :]) / np.maximum(spacing, 1e-300)[:, None]
    return (cands, (cpos, cface, cbary), move, slot, around,
            moved(pos, cpos.reshape(-1, 3)), moved(sface, cface), moved(sbary, cbary), fold)


def _least_angle(t3: np.ndarray) -> np.ndarray:
    """Per candidate triangle ``(c, pairs)``: its minimum angle in degrees (positions ``t3``)."""
    return least_angles(t3.reshape(-1, 3, 3)).reshape(len(t3), -1)


def _per(slot, nv, x):
    """Sums ``(v, c)`` over each corner's triangles of the per-candidate-triangle values ``x (c, pairs)``."""
    nc = len(x)
    bins = (slot[None, :] + nv * np.arange(nc)[:, None]).ravel()
    return np.bincount(bins, weights=np.asarray(x, dtype=np.float64).ravel(), minlength=nv * nc).reshape(nc, nv).T


def _score(verts, q, pos, sface, sbary, flipped, faces, incidence, adj, place, closest, normals, rings):
    """Candidates ``(v, c, 3)`` for the corners ``verts``, their placement and their scores ``(v, c)``
    (module doc); ``normals``: face normals, smooth normals and their faces, the face across each side."""
    source_normals, smooth_normals, smooth_faces, across = normals[:4]
    cands, placed, move, slot, tri_index, t3, cf, _, fold = _candidates(
        verts, q, pos, sface, sbary, faces, incidence, adj, place, rings)
    nv, nc = move.shape
    least = _least_angle(t3)
    nrm = _normals(t3).reshape(-1, 3)
    # only triangles flipped now or not clearly with the source faces their corners lie on are tested
    cos = corner_min(dot_as_einsum(nrm[:, None, :], gather(source_normals, cf.reshape(-1, 3))))
    flip = np.zeros(len(nrm), dtype=bool)
    per = lambda x: _per(slot, nv, x)   # noqa: E731
    # not those of candidates that fold the grid on the sphere (scored inf whatever they are)
    folds = (per(fold) > 0).T                        # (c, v)
    suspect = (((cos < SUSPECT_COS) | np.broadcast_to(flipped[tri_index], (nc, len(tri_index))).ravel())
               & ~folds[:, slot].ravel())

    def test(sus):
        """The closest-point flip test of the triangles ``sus`` (flat indices): ``flip`` and ``cos`` there."""
        if not len(sus):
            return
        # the nearest sites' triangles, without the proof: centres of candidate triangles can lie deep inside
        cc = closest.query(corner_sum(t3.reshape(-1, 3, 3)[sus]) / 3, k=6, exact=False)
        # the strict test of the module doc
        smooth = np.einsum("kj,kjd->kd", cc.bary, gather(smooth_normals, gather(smooth_faces, cc.face)))
        ns = gather(nrm, sus)
        low = np.argmin(cc.bary, axis=1)
        other = across[cc.face, (low + 1) % 3]             # the face across the edge opposite that corner
        on_edge = (cc.bary[np.arange(len(low)), low] <= 1e-6) & (other >= 0)
        flip[sus] = ((np.einsum("ij,ij->i", ns, smooth) < 0)
                     | (np.einsum("ij,ij->i", ns, gather(source_normals, cc.face)) < 0)
                     | (on_edge & (np.einsum("ij,ij->i", ns, gather(source_normals, np.maximum(other, 0))) < 0)))
        # the smaller cosine; where the closest point is on an edge, the face of the two with the lower index (no arbitrary pick)
        face = np.where(on_edge, np.minimum(cc.face, other), cc.face)
        cos[sus] = np.minimum(
            np.einsum("ij,ij->i", ns, smooth / np.maximum(row_norm(smooth), 1e-300)[:, None]),
            np.einsum("ij,ij->i", ns, gather(source_normals, face)))

    thin = least < MIN_ANGLE_DEG
    degenerate, thin_count = per(least < DEGENERATE_DEG), per(thin)

    def scores():
        # rounded, so that a rotated copy of the source takes the same choices; a degenerate triangle (the
        # report's angle rule) weighs as much as a flipped one, so no move trades one for the other
        deficit = np.maximum(0.0, DEFICIT_COS - cos).reshape(nc, -1)
        return np.where(folds.T, np.inf, 1e4 * (per(flip.reshape(nc, -1)) + degenerate) + 1e2 * thin_count
                        + np.round(DEFICIT_WEIGHT * per(deficit) + move, 6))

    # branch and bound: a candidate scores at least its score with no triangle flipped and no shortfall
    # (``bound``), so the test is made first for no move and the ``TESTED_FIRST`` candidates of the lowest
    # bounds, then only for the others whose bound is within the best score found: the rest cannot be
    # the best, and the choices are those of testing every candidate (Male_Casual: 25% fewer tests)
    bound = np.where(folds.T, np.inf, 1e4 * (0.0 + degenerate) + 1e2 * thin_count + np.round(move, 6))
    exact = per(suspect.reshape(nc, -1)) == 0                 # (v, c): no test needed
    tested = np.zeros((nv, nc), dtype=bool)
    tested[np.arange(nv)[:, None], np.argsort(bound, axis=1, kind="stable")[:, :TESTED_FIRST]] = True
    tested[:, 0] = True
    tested &= ~exact
    test(np.flatnonzero(suspect & tested.T[:, slot].ravel()))
    score = scores()
    best = np.where(tested | exact, score, np.inf).min(axis=1)
    rest = ~(tested | exact) & (bound <= (best + 1e-6 * np.maximum(1.0, np.abs(best)))[:, None])
    test(np.flatnonzero(suspect & rest.T[:, slot].ravel()))
    score = np.where(tested | exact | rest, scores(), np.inf)
    return cands, placed, score


def corner_cosines(pos, sface, source_normals) -> np.ndarray:
    """Cosines ``(..., 3)`` of the normals of triangles given by their corners' positions
    ``pos (..., 3, 3)`` with the normals of the source faces ``sface (..., 3)`` their corners lie on."""
    return dot_as_einsum(_normals(pos)[..., None, :], gather(source_normals, sface))


def _alignment(pos, sface, source_normals) -> np.ndarray:
    """Cosine ``(...)`` of triangles with the nearest of their corners' source face normals
    (:func:`corner_cosines`; flat normals, and the best of the three: a triangle across a sharp crease,
    whose corners lie on both sides, is not counted as turned away)."""
    return corner_max(corner_cosines(pos, sface, source_normals))


def _align_score(verts, q, pos, sface, sbary, flipped, faces, incidence, adj, place, closest, normals, rings):
    """Like :func:`_score`, for the alignment round (module doc), without closest-point queries: a
    candidate triangle risks a flip where its normal is against one of its corners' source faces; its
    shortfall is against ``ALIGN_COS`` (:func:`_alignment`); its sag is its centre's distance from the
    nearest of its corners' source planes."""
    source_normals, _, _, _, plane_points, pct = normals
    cands, placed, move, slot, _, t3, cf, _, fold = _candidates(
        verts, q, pos, sface, sbary, faces, incidence, adj, place, ALIGN_RINGS, ALIGN_DIRECTIONS)
    nv, nc = move.shape
    least = _least_angle(t3)
    face_cos = corner_cosines(t3, cf, source_normals)
    risk = corner_min(face_cos) < 0
    thin = least < MIN_ANGLE_DEG
    # % of the diagonal
    sag = pct * corner_min(np.abs(dot_as_einsum((corner_sum(t3) / 3)[:, :, None, :] - gather(plane_points, cf),
                                            gather(source_normals, cf))))
    per = lambda x: _per(slot, nv, x)   # noqa: E731
    score = np.where(per(fold) > 0, np.inf, 1e4 * per(risk) + 1e2 * per(thin)
                     + np.round(ALIGN_WEIGHT * per(np.maximum(0.0, ALIGN_COS - corner_max(face_cos)))
                                + SAG_WEIGHT * per(sag) + move, 6))
    return cands, placed, score


def _corner_cosines_either(nrm, cface, cbary, source_normals, across) -> np.ndarray:
    """Cosines ``(..., 3)`` of triangle normals ``nrm (..., 3)`` with their corners' source faces
    ``cface (..., 3)``, a corner on an edge (barycentrics ``cbary (..., 3, 3)``) taking the better of
    the edge's two faces: a point on a crease belongs to both facets."""
    cos = dot_as_einsum(nrm[..., None, :], gather(source_normals, cface))
    # (only the corners on an edge, few, found at once: ``slot`` = triangle * 3 + corner, on the edge
    # opposite its barycentric ``k``; ascending, a corner at a vertex twice in a row)
    slot, k = np.divmod(np.flatnonzero(cbary.reshape(-1) <= EDGE_BARY), 3)
    other = across[cface.reshape(-1)[slot], (k + 1) % 3]              # the face across that edge
    keep = other >= 0
    slot, other = slot[keep], other[keep]
    if len(slot):
        across_cos = dot_as_einsum(gather(nrm.reshape(-1, 3), slot // 3), gather(source_normals, other))
        # (a corner at a vertex is on two edges: the best of both; np.maximum.at did this 1.6 times slower)
        first = np.flatnonzero(np.r_[True, slot[1:] != slot[:-1]])
        flat, at = cos.reshape(-1), slot[first]
        flat[at] = np.maximum(flat[at], np.maximum.reduceat(across_cos, first))
    return cos


def _crease_deviation(cos: np.ndarray) -> np.ndarray:
    """A triangle's deviation from the facets its corners lie on, from its corners' cosines ``(..., 3)``
    of :func:`_corner_cosines_either`: their shortfalls from 1, summed (0 for a triangle within one facet)."""
    short = 1.0 - cos
    return short[..., 0] + short[..., 1] + short[..., 2]     # (the sum along the axis, without the slow reduction)


def _crease_score(verts, q, pos, sface, sbary, flipped, faces, incidence, adj, place, closest, normals, rings,
                  snaps=None, snaps_placed=None, now=None):
    """Like :func:`_align_score`, for the crease round (module doc): the candidates are ``snaps[verts]``,
    the nearest points of the crease arcs around each corner (:meth:`morph.creases.CreaseArcs.project`),
    within ``CREASE_REACH`` grid spacings; the score, the triangles' :func:`_crease_deviation`. ``now``:
    per lattice face, whether it risks a flip, is thin and minus its deviation, as the corners are (kept up to
    date by the round, where the grid has no fold on the sphere): the score of no move is summed from
    them instead of worked out again, the same values (a third of the triangles scored)."""
    source_normals, _, _, across = normals[:4]
    cands, placed, move, slot, around, t3, cf, cb, fold = _candidates(
        verts, q, pos, sface, sbary, faces, incidence, adj, place, (), given=snaps[verts], placed=snaps_placed,
        current=now is None)
    nv, nc = move.shape
    least = _least_angle(t3)
    best = _corner_cosines_either(_normals(t3), cf, cb, source_normals, across)
    risk = corner_min(best) < 0
    thin = least < MIN_ANGLE_DEG
    per = lambda x: _per(slot, nv, x)   # noqa: E731
    far = move > CREASE_REACH
    score = np.where((per(fold) > 0) | far, np.inf, 1e4 * per(risk) + 1e2 * per(thin)
                     + np.round(CREASE_WEIGHT * per(_crease_deviation(best)) + move, 6))
    if now is None:
        return cands, placed, score
    # no move: its triangles as they are (no fold, no move), summed by :func:`_per` as one candidate
    risk_now, thin_now, aligned_now = now

    def per_now(x):
        return _per(slot, nv, x[around][None])[:, 0]
    stay = 1e4 * per_now(risk_now) + 1e2 * per_now(thin_now) + np.round(CREASE_WEIGHT * per_now(-aligned_now) + 0.0, 6)
    cpos, cface, cbary = placed
    cface, cbary = cface.reshape(nv, nc), cbary.reshape(nv, nc, 3)
    qv = gather(q, verts)
    return (np.concatenate([(qv / row_norm(qv)[:, None])[:, None], cands], axis=1),     # (as _candidates has it)
            (np.concatenate([gather(pos, verts)[:, None], cpos], axis=1),
             np.concatenate([sface[verts][:, None], cface], axis=1).ravel(),
             np.concatenate([gather(sbary, verts)[:, None], cbary], axis=1).reshape(-1, 3)),
            np.concatenate([stay[:, None], score], axis=1))


def repair_flips(q: np.ndarray, placed: tuple, faces: np.ndarray, place, closest, mesh, movable: np.ndarray,
                 passes: int = 24, align: bool = False, diagonal: float | None = None,
                 creases=None, flipped: np.ndarray | None = None, give_up_at: int | None = None) -> tuple[tuple, dict]:
    """Module doc. ``q (n, 3)``: the lattice's directions on the map's sphere, and ``placed``:
    ``place(q)``, where ``place(q) -> (positions, face, bary)`` puts directions on the source ``mesh``
    (``closest`` is its closest-point index);
    ``movable``: points that may move (not pins); ``q`` is moved in place. Returns ``place`` of the new
    directions and ``{"flipped_before", "flipped_after", "thin_before", "thin_after", "moved", "passes",
    "thin_passes"}`` (flipped by the report's test; thin: a minimum angle under ``MIN_ANGLE_DEG``; the
    passes of the flipped-only and of the flipped-and-thin rounds). ``align=True``: the alignment round
    only (module doc), ``passes`` of it, returning ``{"misaligned_before", "misaligned_after", "passes",
    "moved", "reverted"}`` (triangles under ``ALIGN_COS``; points it moved, and moves it undid);
    ``creases`` (a :class:`morph.creases.CreaseArcs` of the map): the crease round instead (module doc),
    with ``{"straddling_before", "straddling_after", ...}`` in place of the misaligned counts;
    ``diagonal``: its unit of length (that of the source's box in the lattice frame, so that a rotated
    copy takes the same moves; the source's own by default). ``flipped`` (not for the alignment and
    crease rounds): :func:`flipped_faces` of ``placed``, where the caller has it (a full test is 50-140 ms
    at 64x128); it is left holding that of the returned placement. ``give_up_at``: where the flipped-only
    round leaves at least this many flipped, the thin round is not run (``"gave_up": True``): for a caller
    that only keeps a repair leaving fewer (the thin round can leave more or fewer; where it would have
    left fewer, this gives up a repair the caller would have kept)."""
    from functools import partial

    from scipy.sparse import coo_matrix

    from .lattice import face_incidence, faces_touching, vertex_normals

    crease = creases is not None
    align = align or crease      # (the crease round is an alignment round with its own candidates and score)

    source_normals = mesh.face_normals()
    wv, smooth_faces = mesh.welded
    smooth_normals = vertex_normals(wv, smooth_faces)
    # the face across each side (side k joins corners k and k+1, the edge opposite corner k+2; -1 where
    # not exactly one)
    across = face_across(smooth_faces)[:, [2, 0, 1]]
    diagonal = diagonal or mesh.diagonal
    normals = (source_normals, smooth_normals, smooth_faces, across, mesh.vertices[mesh.faces[:, 0]],
               100.0 / diagonal)
    n = len(q)
    pos, sface, sbary = (x.copy() for x in placed)
    # (the alignment round checks the faces it moves exactly, at the end)
    if align:
        flipped = np.zeros(len(faces), dtype=bool)
    elif flipped is None:
        flipped = _flipped(pos, sface, faces, np.arange(len(faces)), closest, source_normals, mesh.normals_at)
    before = int(flipped.sum())
    incidence = face_incidence(faces, n)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    adj = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    adj = ((adj + adj.T) > 0).tocsr()
    indptr, indices = adj.indptr.tolist(), adj.indices     # (the greedy pick's neighbours, per point)
    moved = np.zeros(n, dtype=bool)
    thin = min_angles(pos, faces) < MIN_ANGLE_DEG
    risky = np.zeros(len(faces), dtype=bool)

    def alignment(which):
        """The alignment round's figure of the faces ``which``: :func:`_alignment`, or in the crease
        round minus :func:`_crease_deviation` (so that both read "below the limit is bad")."""
        t = faces[which]
        if crease:
            cos = _corner_cosines_either(_normals(pos[t]), sface[t], sbary[t], source_normals, across)
            risky[which] = corner_min(cos) < 0      # (the crease scorer's risk of a flip, as the faces are)
            return -_crease_deviation(cos)
        return _alignment(pos[t], sface[t], source_normals)

    def refresh(near, flips):
        """The masks of the faces ``near`` after their corners moved (``flips``: the cheap flip test too)."""
        thin[near] = min_angles(pos, faces[near]) < MIN_ANGLE_DEG
        if align:
            aligned[near] = alignment(near)
        if flips:
            flipped[near] = _flipped(pos, sface, faces, near, closest, source_normals, mesh.normals_at)

    counts = []     # the last run's count() before its passes and after each

    def run(bad, count, passes, scorer=_score, wide=True, chunk=CHUNK, within=None):
        """Passes over the corners of the faces ``bad()`` until ``count()`` stalls; returns the passes.
        ``within(verts)``: the corners among ``verts`` that have a candidate (all where None)."""
        rings, best_count, stale = RINGS, count(), 0
        counts[:] = [best_count]
        settled = np.zeros(n, dtype=bool)    # scored with its neighbours where they are now: no move
        p = 0
        for p in range(1, passes + 1):
            verts = sorted_unique(faces[bad()])
            verts = verts[movable[verts] & ~settled[verts]]
            if within is not None:
                verts = within(verts)
            # scored in chunks: the closest-point queries of all candidates at once can be large
            taken = np.zeros(n, dtype=bool)
            blocked = np.zeros(n, dtype=bool)
            if len(verts):
                parts = [scorer(verts[c:c + chunk], q, pos, sface, sbary, flipped, faces, incidence, adj, place, closest, normals, rings)
                         for c in range(0, len(verts), chunk)]
                cands = np.concatenate([x[0] for x in parts])
                cpos = np.concatenate([x[1][0] for x in parts])
                cface = np.concatenate([x[1][1] for x in parts])
                cbary = np.concatenate([x[1][2] for x in parts])
                score = np.concatenate([x[2] for x in parts])
                nv, nc = score.shape
                best = np.argmin(score, axis=1)
                with np.errstate(invalid="ignore"):     # (inf - inf: every candidate folds; best is 0, no move)
                    gain = score[np.arange(nv), 0] - score[np.arange(nv), best]
                still = (best == 0) | (gain < MIN_GAIN)
                settled[verts[still]] = True
                # only moves that unflip, mend a thin triangle or bring a flipped one nearer, the largest
                # gain first, none beside one taken (greedy: the loop only picks, the moves are made after)
                order = np.argsort(-np.round(gain, 6), kind="stable")
                picked = []
                for i, v in zip(order[~still[order]].tolist(), verts[order[~still[order]]].tolist()):
                    if blocked[v]:
                        continue
                    picked.append(i)
                    blocked[indices[indptr[v]:indptr[v + 1]]] = True     # (v itself: the grid has no loops)
                    blocked[v] = True
                picked = np.asarray(picked, dtype=np.int64)
                if len(picked):
                    v, b = verts[picked], best[picked]
                    taken[v] = True
                    q[v] = cands[picked, b]
                    pos[v], sface[v], sbary[v] = cpos[picked, b], cface[picked * nc + b], cbary[picked * nc + b]
            if taken.any():
                moved[taken] = True
                settled[taken] = False
                settled[csr_rows(adj, np.flatnonzero(taken))[1]] = False
                # (the alignment round's flips: checked at the end)
                refresh(faces_touching(faces, taken, n), flips=not align)
            c = count()
            counts.append(c)
            if c < best_count:
                best_count, stale = c, 0
            else:
                stale += 1
            if not taken.any() or stale >= STALE:
                if rings is WIDE_RINGS or not wide:
                    break
                rings, stale = WIDE_RINGS, 0    # the near rings are spent: the wide ones for what is left
                settled[:] = False
        return p

    thin_before = int(thin.sum())
    if not align:
        p = run(lambda: flipped, lambda: int(flipped.sum()), passes) if flipped.any() else 0
        gave_up = give_up_at is not None and flipped.sum() >= give_up_at
        # then the thin triangles (and any flipped one a move leaves): a flip weighs more than any thin one
        p2 = 0 if gave_up else run(lambda: flipped | thin, lambda: len(faces) * int(flipped.sum()) + int(thin.sum()), passes)
        stats = {"flipped_before": before, "flipped_after": int(flipped.sum()), "thin_before": thin_before,
                 "thin_after": int(thin.sum()), "moved": int(moved.sum()), "passes": p, "thin_passes": p2}
        if gave_up:
            stats["gave_up"] = True
        return (pos, sface, sbary), stats
    # the alignment round: triangles turned away from their corners' faces by more than ALIGN_COS
    aligned = alignment(np.arange(len(faces)))
    if crease:
        limit = -CREASE_DEVIATION
        # only triangles with a corner on a face with a crease around it (the others have no candidates)
        near = lambda: creases.near_face[sface[faces]].any(axis=1)   # noqa: E731
        bad = lambda: (aligned < limit) & near()   # noqa: E731
        count = lambda: int(round(1e3 * np.maximum(0.0, -aligned[near()]).sum()))   # noqa: E731
        snaps = np.zeros((n, CREASE_SNAPS, 3))     # a pass's candidates, projected once for the scorer,
        nearest = np.zeros(n)                      # the angle to the nearest,
        projected_at = np.full((n, 3), np.nan)     # and where: projected again only once a corner moved
        # and their placements, on their arcs (the same until the corner is projected again)
        snaps_placed = (np.zeros((n, CREASE_SNAPS), dtype=bool), np.zeros((n, CREASE_SNAPS, 3)),
                        np.zeros((n, CREASE_SNAPS), dtype=sface.dtype), np.zeros((n, CREASE_SNAPS, 3)))
        # (staying put scored from the faces' figures as they are, where the grid has no fold on the
        # sphere: no move of the round folds it then, and staying put folds nothing)
        now = None if sphere_flips(q, faces).any() else (risky, thin, aligned)
        scorer = partial(_crease_score, snaps=snaps, snaps_placed=snaps_placed, now=now)

        def within(verts):     # a crease arc within reach (the move's own measure, :func:`_candidates`)
            again = verts[~(projected_at[verts] == q[verts]).all(axis=1)]
            snaps[again], ang, (spos, sfc, sbc) = creases.project(q[again], sface[again], CREASE_SNAPS)
            # (placed where they lie: on their arc's edge; not the padding where fewer arcs are near)
            snaps_placed[0][again] = np.isfinite(ang)
            snaps_placed[1][again], snaps_placed[2][again], snaps_placed[3][again] = spos, sfc, sbc
            nearest[again], projected_at[again] = ang[:, 0], q[again]
            # (the chord of that angle against the spacing: the candidate's move in grid spacings)
            return verts[2 * np.sin(0.5 * np.minimum(nearest[verts], np.pi)) <= CREASE_REACH * _grid_spacing(verts, q, adj)]
    else:
        limit = ALIGN_COS
        bad = lambda: aligned < limit   # noqa: E731
        count = lambda: int(round(1e3 * np.maximum(0.0, ALIGN_COS - aligned).sum()))   # noqa: E731
        scorer, within = _align_score, None
    misaligned_before = int((aligned < limit).sum())
    q0, pos0, sface0, sbary0, thin0 = q.copy(), pos.copy(), sface.copy(), sbary.copy(), thin.copy()
    p3 = run(bad, count, passes, scorer, wide=False, chunk=CHUNK * (4 if crease else 1), within=within)
    # the report's own test on the triangles the round moved: it may not leave one flipped or thin
    touched = faces_touching(faces, moved, n)
    # nor one farther from the source than it was, beyond the F-score's 0.5% of the diagonal
    # (with a margin, so that a rotated copy of the source undoes the same moves): ``far``; the tests
    # before the round are made only where they can decide (a face flipped now, or farther than the
    # bound), so ``was``/``far`` are known there and unknown (False / inf) elsewhere
    near_enough, margin = FAR_PCT / 100.0 * diagonal, 1e-6 * diagonal
    was, far = np.zeros(len(touched), dtype=bool), np.full(len(touched), np.inf)
    known = np.zeros(len(touched), dtype=bool)

    def before(need):
        idx = np.flatnonzero(need & ~known)
        if len(idx):
            was[idx], d = _flipped_exact(pos0, faces, touched[idx], closest, mesh.normals_at)
            far[idx] = np.maximum(d, near_enough) + margin
            known[idx] = True
    reverted = 0
    now, dist = _flipped_exact(pos, faces, touched, closest, mesh.normals_at)
    flipped[touched] |= now
    while len(touched):
        before(flipped[touched] | (dist > near_enough + margin))
        # (and a face folded on the sphere: a corner moved back beside a neighbour that kept its move)
        new = touched[(flipped[touched] & ~was) | (thin[touched] & ~thin0[touched]) | (dist > far)
                      | sphere_flips(q, faces[touched])]
        back = np.zeros(n, dtype=bool)
        back[faces[new].ravel()] = True
        back &= moved
        if not back.any():
            break
        reverted += int(back.sum())
        q[back], pos[back], sface[back], sbary[back] = q0[back], pos0[back], sface0[back], sbary0[back]
        moved &= ~back
        near = faces_touching(faces, back, n)
        refresh(near, flips=True)
        # the report's tests again where a corner went back (all of them among the touched faces)
        now, dist[np.searchsorted(touched, near)] = _flipped_exact(pos, faces, near, closest, mesh.normals_at)
        flipped[near] |= now
    label = "straddling" if crease else "misaligned"
    return (pos, sface, sbary), {f"{label}_before": misaligned_before,
                                 f"{label}_after": int((aligned < limit).sum()), "passes": p3,
                                 "counts": list(counts), "moved": int(moved.sum()), "reverted": reverted}
