"""Open morph's animated glTF in Blender's own importer (bpy from PyPI) and report what Blender sees:
meshes, shape keys (one per further keyframe), the animation of their values over the timeline.

bpy is a 370 MB wheel pinned to one Python version, so it is not a project dependency; run this with an
interpreter that has it (``python3 -m venv /tmp/bpyenv && /tmp/bpyenv/bin/pip install bpy``)::

    /tmp/bpyenv/bin/python tools/blender_import_check.py out/demo/morph.glb [--keyframes 3 --frames 25]

Exit 0 when the file imports with the expected shape keys and an animation, 1 otherwise.
"""

from __future__ import annotations

import argparse
import sys


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("glb")
    ap.add_argument("--keyframes", type=int, help="expected keyframes (shape keys = keyframes - 1)")
    ap.add_argument("--frames", type=int, help="expected frames in the animation")
    args = ap.parse_args()
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    result = bpy.ops.import_scene.gltf(filepath=args.glb)
    meshes = [o for o in bpy.data.objects if o.type == "MESH"]
    ok = result == {"FINISHED"} and len(meshes) == 1
    mesh = meshes[0].data if meshes else None
    keys = [k.name for k in mesh.shape_keys.key_blocks] if mesh is not None and mesh.shape_keys else []
    actions = list(bpy.data.actions)
    frames = None
    if actions:
        lo, hi = actions[0].frame_range
        frames = int(round(hi - lo)) + 1
    print(f"Blender {bpy.app.version_string}: import {sorted(result)}; {len(meshes)} mesh object(s); "
          f"{len(mesh.vertices) if mesh else 0} vertices, {len(mesh.polygons) if mesh else 0} faces; shape keys "
          f"{keys}; actions {[a.name for a in actions]}, frame range {frames} frames")
    if args.keyframes is not None:
        ok = ok and len(keys) == args.keyframes          # Basis + one per further keyframe
    if args.frames is not None:
        ok = ok and frames is not None and abs(frames - args.frames) <= 1
    ok = ok and bool(actions)
    print("OK" if ok else "NOT OK")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
