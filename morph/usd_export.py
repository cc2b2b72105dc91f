"""USD export of a morph (``morph animate --usd``): one ``Mesh`` whose points, normals and display
colours are time-sampled per frame, so any USD tool (usdview, Houdini, Maya, Blender) plays the morph.

The lattices share one topology, so the face arrays are written once. Time codes are the frame numbers,
at the timeline's frames per second; Y is up, one unit is one normalised model diagonal (the frame the
morph happens in). Written with ``usd-core`` (Pixar's ``pxr`` module) to a hidden temporary file, then
renamed into place.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import MorphInputError


SUFFIXES = (".usd", ".usda", ".usdc")


def check_usd_path(path: str | Path) -> Path:
    """One clear error, before any work, for a name USD cannot write."""
    p = Path(path)
    if p.suffix not in SUFFIXES:
        raise MorphInputError(f"--usd {p}: USD files end in .usd, .usda or .usdc")
    return p


def write_usd(path: str | Path, fs, frames: list[int], fps: float = 24.0) -> Path:
    from pxr import Sdf, Usd, UsdGeom, Vt

    from .animate import frame_state

    p = check_usd_path(path)
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetStartTimeCode(float(frames[0]))
    stage.SetEndTimeCode(float(frames[-1]))
    stage.SetTimeCodesPerSecond(fps)
    stage.SetFramesPerSecond(fps)
    root = UsdGeom.Xform.Define(stage, "/morph")
    stage.SetDefaultPrim(root.GetPrim())
    mesh = UsdGeom.Mesh.Define(stage, "/morph/lattice")
    faces = np.asarray(fs.faces, dtype=np.int32)
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.ravel()))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    points, normals, extent = mesh.CreatePointsAttr(), mesh.CreateNormalsAttr(), mesh.CreateExtentAttr()
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    colour = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray,
                                                     UsdGeom.Tokens.vertex)
    for f in frames:
        pos, col, nor, _ = frame_state(fs, f)
        pos32 = np.ascontiguousarray(pos, dtype=np.float32)
        points.Set(Vt.Vec3fArray.FromNumpy(pos32), float(f))
        normals.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(nor, dtype=np.float32)), float(f))
        colour.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(np.clip(col, 0, 1), dtype=np.float32)), float(f))
        extent.Set(Vt.Vec3fArray.FromNumpy(np.stack([pos32.min(axis=0), pos32.max(axis=0)])), float(f))
    tmp = p.with_name(f".{p.stem}.{os.getpid()}.tmp{p.suffix}")   # USD picks the format from the extension
    try:
        stage.GetRootLayer().Export(str(tmp))
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    finally:
        if tmp.exists():
            tmp.unlink()
    return p
