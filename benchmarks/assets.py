"""What the benchmarks share: the asset root (``MORPH_ASSETS``, by default ``../shared/meshes``) and the
keyframes of the paper's duck -> triceratops pair. Run the benchmarks as scripts
(``python benchmarks/NAME.py``), so this folder is on the import path."""

from __future__ import annotations

import os
from pathlib import Path

ASSETS = Path(os.environ.get("MORPH_ASSETS", Path(__file__).resolve().parents[2] / "shared" / "meshes")).resolve()

#: ``[[keyframe]]`` tables of the duck (turned to face +Z like the others) and the triceratops
DUCK_TRICERATOPS = f"""
[[keyframe]]
mesh = "{ASSETS}/khronos_duck/Duck.glb"
yaw = -90.0
[[keyframe]]
mesh = "{ASSETS}/quaternius/Triceratops/Triceratops.obj"
"""
