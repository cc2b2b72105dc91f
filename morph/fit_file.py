"""``morph fit`` as a Python function: read a mesh, fit, and write the lattice, export and report.

Everything is validated before anything is written; outputs are written atomically, so a failure
leaves no output file behind.
"""

from __future__ import annotations

import datetime
import hashlib
import sys
from pathlib import Path

from . import config
from .atomic import atomic_write_json, check_writable
from .errors import MorphInputError
from .export import check_export_path, export_lattice
from .fit import FitResult, fit
from .lattice import check_resolution
from .lattice_file import save_lattice
from .mesh_io import load_mesh, topology
from .settings import FitSettings


def load_fit_settings(path: str | Path | None) -> FitSettings:
    """The ``[fit]`` table of a settings file (or the defaults)."""
    if path is None:
        return FitSettings()
    data = config.load_toml(path)
    unknown = [k for k in data if k != "fit"]
    if unknown:
        raise MorphInputError(f"{path}: {unknown[0]}: unknown table (a settings file holds one [fit] table)")
    return config.parse(data.get("fit", {}), FitSettings, f"{path}: fit")


def sha256_of(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def topology_warnings(mesh) -> list[str]:
    """What a single genus-0 lattice cannot cover exactly, in words."""
    topo = topology(mesh)
    out = []
    if topo["bodies"] > 1:
        out.append(f"{mesh.path}: {topo['bodies']} separate bodies; one lattice fits their outer envelope")
    if topo["boundary_edges"]:
        out.append(f"{mesh.path}: open mesh ({topo['boundary_edges']} boundary edges); the lattice closes the holes")
    if topo["genus"] not in (0, None):
        out.append(f"{mesh.path}: genus {topo['genus']} (has {topo['genus']} handle(s)); a genus-0 lattice "
                   "cannot follow the hole(s)")
    if topo["nonmanifold_edges"]:
        out.append(f"{mesh.path}: {topo['nonmanifold_edges']} non-manifold edges")
    return out


def fit_file(mesh_path, rows=None, cols=None, texture=None, settings_path=None, output=None,
             export=None, report=None, heatmap=None, stage=None):
    """Fit one mesh file. Returns ``(FitResult, report_dict)``; writes only what was asked for."""
    settings = load_fit_settings(settings_path)
    changes = {}
    for flag, name, value in (("--rows", "rows", rows), ("--cols", "cols", cols)):
        if value is not None:
            try:
                check_resolution(value if name == "rows" else settings.rows, value if name == "cols" else settings.cols)
            except MorphInputError as exc:
                raise MorphInputError(f"{flag}: {str(exc).split(': ', 1)[1]}") from None
            changes[name] = value
    if stage is not None:
        changes["refine"] = stage == "refined"
    settings = settings.replace(**changes) if changes else settings
    # check every output location before doing any work
    outputs = [(output, "lattice"), (report, "report"), (heatmap, "heat map")]
    if export is not None:
        check_export_path(export)
        outputs.append((export, "export"))
    for path, what in outputs:
        if path is not None:
            check_writable(path, what)
    if heatmap is not None and report is None:
        raise MorphInputError("--heatmap: needs --report (the picture is part of the fit report)")
    mesh = load_mesh(mesh_path, texture=texture)
    result: FitResult = fit(mesh, settings)
    result.stats.warnings[:0] = topology_warnings(mesh)
    from .report import fit_report
    rep = fit_report(mesh, result.lattice, result.stats)
    refined = result.stats.refine or {}
    for note in refined.get("repairs", ()):
        result.stats.warnings.append(f"{mesh.path}: for the spherical map: {note}")
    if "why_not_spherical" in refined:
        result.stats.warnings.append(f"{mesh.path}: refined as an envelope ({refined['why_not_spherical']})")
    if result.stats.warnings or rep["distance"]["uncovered_area_share"] > 0.01:
        result.stats.warnings.append(
            f"{mesh.path}: {100 * rep['distance']['uncovered_area_share']:.1f}% of the source area is uncovered "
            "(farther than 0.5% of the diagonal from the lattice)")
    rep["warnings"] = list(result.stats.warnings)
    from . import backend
    provenance = {"source": str(mesh_path), "source_sha256": sha256_of(mesh_path),
                  "texture": None if texture is None else str(texture),
                  "software": {"morph": _version(), **backend.versions()},
                  "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                  "argv": sys.argv}
    lattice = result.lattice.replace(meta={"settings": config.to_dict(settings), "provenance": provenance})
    result = FitResult(lattice, result.stats)
    rep["provenance"] = provenance
    rep["settings"] = config.to_dict(settings)
    if output is not None:
        save_lattice(output, lattice)
    if export is not None:
        export_lattice(export, lattice)
    if report is not None:
        atomic_write_json(report, rep)
    if heatmap is not None:
        from .heatmap import write_heatmap
        write_heatmap(heatmap, mesh, lattice)
    return result, rep


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("morph")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        return "0+unknown"
