"""The lattice file: a NumPy ``.npz`` archive that round-trips a :class:`~morph.lattice.Lattice` exactly.

Contents: one array per field of ``Lattice.ARRAYS`` (stored in its own dtype, so values come back
bit for bit) and ``meta``, a UTF-8 JSON document::

    {"format": "morph-lattice", "version": 1, "rows": R, "cols": C,
     "ellipsoid": {"center": [...], "radii": [...], "world_from_local": [[...]]},
     "settings": {... the [fit] table used ...},
     "provenance": {"source": path, "source_sha256": ..., "software": {...}, "created": ISO time, ...}}

Open it with ``numpy.load(path)`` from any tool; ``json.loads(str(npz["meta"]))`` gives the metadata.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .atomic import atomic_write
from .errors import MorphInputError
from .lattice import Ellipsoid, Lattice

FORMAT = "morph-lattice"
VERSION = 1


def save_lattice(path: str | Path, lattice: Lattice) -> Path:
    meta = dict(lattice.meta)
    meta.update(format=FORMAT, version=VERSION, rows=lattice.rows, cols=lattice.cols,
                ellipsoid=lattice.ellipsoid.to_dict())
    arrays = {k: getattr(lattice, k) for k in Lattice.ARRAYS}

    def write(tmp):
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, meta=np.array(json.dumps(meta, sort_keys=True)), **arrays)

    return atomic_write(path, write)


def load_lattice(path: str | Path) -> Lattice:
    p = Path(path)
    if not p.is_file():
        raise MorphInputError(f"{p}: no such lattice file")
    try:
        with np.load(p, allow_pickle=False) as npz:
            meta = json.loads(str(npz["meta"]))
            arrays = {k: npz[k] for k in Lattice.ARRAYS}
    except (OSError, ValueError, KeyError) as exc:
        raise MorphInputError(f"{p}: not a morph lattice file ({exc})") from exc
    if meta.get("format") != FORMAT:
        raise MorphInputError(f"{p}: not a morph lattice file (format {meta.get('format')!r})")
    if meta.get("version") != VERSION:
        raise MorphInputError(f"{p}: lattice file version {meta.get('version')} is not supported (expected {VERSION})")
    rows, cols = int(meta["rows"]), int(meta["cols"])
    ellipsoid = Ellipsoid.from_dict(meta["ellipsoid"])
    extra = {k: v for k, v in meta.items() if k not in ("format", "version", "rows", "cols", "ellipsoid")}
    return Lattice(rows=rows, cols=cols, ellipsoid=ellipsoid, meta=extra, **arrays)
