"""The fit report: how close a fitted lattice is to its source, measured, not assumed.

Distances are exact point-to-triangle distances (:mod:`morph.closest`) from area-weighted samples
(plus every vertex) of one surface to the other, both ways, in % of the source's bounding-box
diagonal: mean, p95 and max each way; Chamfer = mean of the two mean distances; Hausdorff = the larger
of the two maxima. The F-score at a threshold ``tau`` is the harmonic mean of precision (share of
lattice samples within ``tau`` of the source) and recall (share of source samples within ``tau`` of the
lattice). Uncovered area: the share of source samples farther than 0.5% of the diagonal from the lattice.
Normal deviation: the angle between the source's face normal at each source sample and the lattice's
face normal at its closest lattice point (and the other way round), averaged.

Lattice face quality: degenerate faces (area below ``1e-12`` of the squared diagonal, or an angle
below 1e-3 degrees), flipped faces (normal opposite to the source's normal at the closest source point
of the face's centre: the face normal there, or on an edge or at a vertex of the source the
angle-weighted pseudo-normal, :meth:`morph.mesh_io.SourceMesh.normals_at`), and minimum-angle percentiles.
"""

from __future__ import annotations

import numpy as np

from .closest import ClosestPointIndex, sample_surface
from .face_geometry import COLUMNS_FROM, FaceGeometry
from .lattice import CASE_NAMES, STATUS_NAMES, Lattice
from .mesh_io import SourceMesh, topology
from .spherical import gather, interior_cosines

SAMPLES = 20000


def triangle_angles(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Interior angles ``(m, 3)`` in degrees."""
    return np.stack([np.degrees(np.arccos(np.clip(c, -1, 1))) for c in interior_cosines(gather(points, faces))], axis=1)


def min_angles(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Minimum interior angle ``(m,)`` in degrees: ``triangle_angles(...).min(axis=1)``, bit for bit
    (the arc cosine of the largest cosine), twice as fast; from ``COLUMNS_FROM`` faces on, its corners
    gathered coordinate by coordinate (:class:`morph.face_geometry.FaceGeometry`: 16k faces 2.0 -> 1.5 ms)."""
    if len(faces) >= COLUMNS_FROM:
        return _least_angle(FaceGeometry(points, faces).interior_cosines())
    return least_angles(gather(points, faces))


def least_angles(t: np.ndarray) -> np.ndarray:
    """:func:`min_angles` of triangles given by their corners ``t (m, 3, 3)``."""
    return _least_angle(interior_cosines(t))


def _least_angle(cosines: list) -> np.ndarray:
    c0, c1, c2 = cosines
    return np.degrees(np.arccos(np.clip(np.maximum(np.maximum(c0, c1), c2), -1, 1)))


def degenerate_faces(points: np.ndarray, faces: np.ndarray, diagonal: float) -> np.ndarray:
    """Mask ``(m,)`` of degenerate triangles: area below 1e-12 of the squared diagonal or an angle
    below 1e-3 degrees."""
    t = gather(points, faces)
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    return (area <= 1e-12 * diagonal ** 2) | (min_angles(points, faces) < 1e-3)


def face_quality(points: np.ndarray, faces: np.ndarray, diagonal: float,
                 src_index: ClosestPointIndex | None = None, source: SourceMesh | None = None) -> dict:
    """Degenerate / flipped counts and minimum-angle statistics of a triangle mesh; flipped (module doc)
    where ``source`` (with its closest-point index ``src_index``) is given."""
    t = gather(points, faces)
    cross = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    ang = min_angles(points, faces)
    degenerate = degenerate_faces(points, faces, diagonal)
    out = {"faces": int(len(faces)), "degenerate": int(degenerate.sum()),
           "min_angle_deg": {"min": float(ang.min()), "p1": float(np.percentile(ang, 1)),
                             "p5": float(np.percentile(ang, 5)), "p50": float(np.percentile(ang, 50))},
           "share_min_angle_ge_2deg": float((ang >= 2.0).mean())}
    if source is not None:
        c = (src_index or ClosestPointIndex(source.vertices, source.faces)).query(t.mean(axis=1))
        n = cross / np.maximum(np.linalg.norm(cross, axis=1, keepdims=True), 1e-300)
        out["flipped"] = int(((np.einsum("ij,ij->i", n, source.normals_at(c.face, c.bary)) < 0) & ~degenerate).sum())
    return out


def _stats(d: np.ndarray, diag: float) -> dict:
    pct = 100.0 / diag
    return {"mean": float(d.mean() * pct), "p95": float(np.percentile(d, 95) * pct), "max": float(d.max() * pct)}


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0)))


def surface_comparison(mesh: SourceMesh, points: np.ndarray, faces: np.ndarray,
                       src_index: ClosestPointIndex | None = None, samples: int = SAMPLES) -> dict:
    """Two-way distances, Chamfer, Hausdorff, F-scores, uncovered share and normal deviation (module doc)."""
    diag = mesh.diagonal
    src_index = src_index or ClosestPointIndex(mesh.vertices, mesh.faces)
    lat_index = ClosestPointIndex(points, faces)
    src_fn = mesh.face_normals()
    lat = gather(points, faces)
    lat_fn = np.cross(lat[:, 1] - lat[:, 0], lat[:, 2] - lat[:, 0])
    lat_fn /= np.maximum(np.linalg.norm(lat_fn, axis=1, keepdims=True), 1e-300)
    valid = mesh.face_areas() > 0
    s_pts, s_face = sample_surface(mesh.vertices, mesh.faces[valid], samples, seed=1)
    s_face = np.flatnonzero(valid)[s_face]
    l_pts, l_face = sample_surface(points, faces, samples, seed=2)
    # add the vertices: maxima are often there
    s_pts = np.concatenate([s_pts, mesh.vertices])
    s_face = np.concatenate([s_face, _vertex_face(mesh.faces, len(mesh.vertices))])
    l_pts = np.concatenate([l_pts, points])
    l_face = np.concatenate([l_face, _vertex_face(faces, len(points))])
    src_to_lat = lat_index.query(s_pts)
    lat_to_src = src_index.query(l_pts)
    d_sl, d_ls = src_to_lat.distance, lat_to_src.distance
    out = {"samples_per_side": samples, "diagonal": diag,
           "source_to_lattice_pct": _stats(d_sl, diag), "lattice_to_source_pct": _stats(d_ls, diag)}
    out["chamfer_pct"] = 0.5 * (out["source_to_lattice_pct"]["mean"] + out["lattice_to_source_pct"]["mean"])
    out["hausdorff_pct"] = max(out["source_to_lattice_pct"]["max"], out["lattice_to_source_pct"]["max"])
    for tau in (0.5, 1.0):
        thr = tau / 100.0 * diag
        recall = float((d_sl <= thr).mean())
        precision = float((d_ls <= thr).mean())
        f = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
        out[f"fscore_{tau:g}pct"] = {"f": f, "precision": precision, "recall": recall}
    out["uncovered_area_share"] = float((d_sl[:samples] > 0.005 * diag).mean())
    a1 = _angle(src_fn[s_face[:samples]], lat_fn[src_to_lat.face[:samples]])
    a2 = _angle(lat_fn[l_face[:samples]], src_fn[lat_to_src.face[:samples]])
    out["normal_deviation_deg"] = {"mean": float(0.5 * (a1.mean() + a2.mean())),
                                   "source_to_lattice": float(a1.mean()), "lattice_to_source": float(a2.mean())}
    return out


def _vertex_face(faces: np.ndarray, n: int) -> np.ndarray:
    """One incident face per vertex (for normals of vertex samples); unused vertices get face 0."""
    out = np.zeros(n, dtype=np.int64)
    out[faces[:, 0]] = np.arange(len(faces))
    return out


def fit_report(mesh: SourceMesh, lattice: Lattice, stats, src_index: ClosestPointIndex | None = None) -> dict:
    """The whole report as plain JSON-able data."""
    src_index = src_index or ClosestPointIndex(mesh.vertices, mesh.faces)
    faces = lattice.faces
    status_counts = {STATUS_NAMES[i]: int((lattice.status == i).sum()) for i in range(len(STATUS_NAMES))}
    case_counts = {CASE_NAMES[i]: int((lattice.color_case == i).sum()) for i in range(len(CASE_NAMES))}
    report = {
        "source": {"path": mesh.path, "vertices": int(len(mesh.vertices)), "faces": int(len(mesh.faces)),
                   "diagonal": mesh.diagonal, "topology": topology(mesh)},
        "lattice": {"rows": lattice.rows, "cols": lattice.cols, "points": lattice.n_points,
                    "faces": int(len(faces)), "ellipsoid": lattice.ellipsoid.to_dict()},
        "hit_rate": {"initial": stats.hit_rate_initial, "after_arc_division": stats.hit_rate_after_arcs,
                     "after_repair": stats.hit_rate_final},
        "arc_division": {"rows": len(stats.arc_rows), "arcs_per_row": {str(k): v for k, v in stats.arc_rows.items()}},
        "status_counts": status_counts,
        "attribute_cases": case_counts,
        "distance": surface_comparison(mesh, lattice.positions, faces, src_index),
        "quality": face_quality(lattice.positions, faces, mesh.diagonal, src_index, mesh),
        "refinement": stats.refine,
        "rays": stats.rays,
        "timings_ms": stats.timings_ms,
        "warnings": list(stats.warnings),
    }
    return report


def summary(report: dict) -> str:
    """A short human summary for the terminal."""
    d, q = report["distance"], report["quality"]
    lines = [
        f"{report['source']['path']}: {report['lattice']['rows']}x{report['lattice']['cols']} lattice, "
        f"{report['lattice']['faces']} faces",
        f"  hit rate {100 * report['hit_rate']['initial']:.1f}% -> arcs {100 * report['hit_rate']['after_arc_division']:.1f}%"
        f" -> repaired {100 * report['hit_rate']['after_repair']:.1f}%  ({report['status_counts']['interpolated']} interpolated)",
        f"  chamfer {d['chamfer_pct']:.3f}%  hausdorff {d['hausdorff_pct']:.2f}%  F@0.5% {d['fscore_0.5pct']['f']:.3f}"
        f"  normals {d['normal_deviation_deg']['mean']:.1f} deg  uncovered {100 * d['uncovered_area_share']:.1f}%",
        f"  faces: {q['degenerate']} degenerate, {q.get('flipped', 0)} flipped, min angle p1 {q['min_angle_deg']['p1']:.2f} deg",
        "  time: " + ", ".join(f"{k} {v:.0f} ms" for k, v in report["timings_ms"].items()),
    ]
    r = report.get("refinement") or {}
    if r.get("method"):      # which refinement ran, and why not the spherical map where it did not
        notes = [f"not the spherical map: {r['why_not_spherical']}"] if "why_not_spherical" in r else []
        if r.get("layout"):
            notes.append(f"rings {r['layout']}")
        if (r.get("relax") or {}).get("kept"):
            notes.append("lattice relaxed on the model")
        if r.get("flip_repair"):
            m = r["flip_repair"]
            local = m.get("local_relax") or {}
            notes.append(f"flip repair: flipped {m['flipped_before']} -> {m['flipped_after']}"
                         + (f" (relaxed around the last {local['flipped_before']})" if local.get("kept") else "")
                         + (f", under 2 deg {m['thin_before']} -> {m['thin_after']}" if "thin_before" in m else ""))
            if m.get("align"):
                a = m["align"]
                notes.append(f"turned over 30 deg {a['misaligned_before']} -> {a['misaligned_after']}")
            if m.get("creases"):
                c = m["creases"]
                notes.append(f"across creases {c['straddling_before']} -> {c['straddling_after']} ({c['moved']} points onto them)")
        lines.insert(2, "  refined: " + "; ".join([r["method"]] + notes))
    return "\n".join(lines)
