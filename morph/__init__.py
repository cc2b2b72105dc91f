"""morph: 3D morphing of models with different topologies through one shared ellipsoid lattice.

The method is Yumoto, Suzuki and Sasaki's "3D morphing using oval-spherical mesh" (Fujitsu
Laboratories): every model is wrapped by the same ellipsoid lattice, which is shrunk onto it by ray
casting per latitude ring toward reference points; the fitted lattices share one topology, so a morph
is an interpolation of lattice positions and attributes.

A short tour::

    import morph
    mesh = morph.load_mesh("Duck.glb")                   # trimesh -> flat triangles + attributes
    result = morph.fit(mesh, morph.FitSettings(rows=64, cols=128))
    lattice = result.lattice                              # frozen value: positions (n, 3), colours, ...
    morph.save_lattice("duck.lattice.npz", lattice)        # exact round trip
    morph.export_lattice("duck_fit.ply", lattice)          # an ordinary mesh for other tools
    report = morph.fit_report(mesh, lattice, result.stats) # measured distances and face quality

Modules, in dependency order: ``errors``, ``color``, ``texture``, ``mesh_io``, ``lattice``, ``backend``
(the one place that imports Mitsuba / Dr.Jit), ``raycast`` / ``raycast_numpy``, ``closest``,
``attributes``, ``slices``, ``config``, ``settings``, ``fit``, ``refine``, ``report``, ``heatmap``,
``lattice_file``, ``gltf``, ``export``, ``fit_file``, ``winding``, ``atomic``; for sequences
``timeline``, ``frames`` (frame specs), ``render_settings`` (the scene file's render tables),
``scene_file``, ``interpolate``, ``animate``; ``cli`` last. Rendering lives in the sibling package ``render``.
"""

from .errors import MorphBackendError, MorphError, MorphInputError
from .mesh_io import SourceMesh, load_mesh
from .lattice import Ellipsoid, Lattice
from .settings import FitSettings
from .fit import FitResult, fit
from .report import fit_report
from .lattice_file import load_lattice, save_lattice
from .export import export_lattice

__all__ = ["MorphError", "MorphInputError", "MorphBackendError", "SourceMesh", "load_mesh", "Ellipsoid",
           "Lattice", "FitSettings", "FitResult", "fit", "fit_report", "load_lattice", "save_lattice",
           "export_lattice"]
