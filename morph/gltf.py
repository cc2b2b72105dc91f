"""A small glTF 2.0 binary (GLB) writer: meshes with POSITION, NORMAL, TEXCOORD_0, COLOR_0 and indices,
optional morph targets and a weights animation. Written by hand (not through trimesh) because trimesh
cannot store vertex colours and UVs together, nor morph targets.

Conventions of the format, applied here: ``COLOR_0`` is **linear** float RGB; texture coordinates have
their origin at the top left, so the ``v``-up UVs used inside morph are written as ``1 - v``.
"""

from __future__ import annotations

import json
import struct

import numpy as np

FLOAT, UINT32 = 5126, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963


class GlbBuilder:
    """Accumulates buffer views and accessors; :meth:`write` produces the GLB file."""

    def __init__(self):
        self.blob = bytearray()
        self.doc = {"asset": {"version": "2.0", "generator": "morph"}, "buffers": [], "bufferViews": [],
                    "accessors": [], "meshes": [], "nodes": [], "scenes": [{"nodes": []}], "scene": 0}

    def accessor(self, data: np.ndarray, kind: str, target: int | None = ARRAY_BUFFER,
                 minmax: bool = False) -> int:
        data = np.ascontiguousarray(data)
        comp = UINT32 if data.dtype.kind in "ui" else FLOAT
        data = data.astype(np.uint32 if comp == UINT32 else np.float32)
        while len(self.blob) % 4:
            self.blob.append(0)
        view = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": data.nbytes}
        if target is not None:
            view["target"] = target
        self.blob.extend(data.tobytes())
        self.doc["bufferViews"].append(view)
        acc = {"bufferView": len(self.doc["bufferViews"]) - 1, "componentType": comp,
               "count": int(data.shape[0]), "type": kind}
        if minmax:
            flat = data.reshape(len(data), -1)
            acc["min"] = flat.min(axis=0).tolist()
            acc["max"] = flat.max(axis=0).tolist()
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def add_mesh(self, name: str, positions, faces, normals=None, colors=None, uv=None,
                 targets: list[dict] | None = None, weights=None, extras: dict | None = None) -> int:
        attrs = {"POSITION": self.accessor(positions, "VEC3", minmax=True)}
        if normals is not None:
            attrs["NORMAL"] = self.accessor(normals, "VEC3")
        if uv is not None:
            uv = np.asarray(uv, dtype=np.float64).copy()
            uv[:, 1] = 1.0 - uv[:, 1]
            attrs["TEXCOORD_0"] = self.accessor(np.nan_to_num(uv), "VEC2")
        if colors is not None:
            attrs["COLOR_0"] = self.accessor(np.clip(colors, 0.0, None), "VEC3")
        prim = {"attributes": attrs, "mode": 4,
                "indices": self.accessor(np.asarray(faces).reshape(-1), "SCALAR", ELEMENT_ARRAY_BUFFER)}
        mesh = {"name": name, "primitives": [prim]}
        if targets:
            prim["targets"] = [{k: self.accessor(v, "VEC3", minmax=(k == "POSITION")) for k, v in t.items()}
                               for t in targets]
            mesh["weights"] = list(weights if weights is not None else [0.0] * len(targets))
        if extras:
            mesh["extras"] = extras
        self.doc["meshes"].append(mesh)
        self.doc["nodes"].append({"name": name, "mesh": len(self.doc["meshes"]) - 1})
        node = len(self.doc["nodes"]) - 1
        self.doc["scenes"][0]["nodes"].append(node)
        return node

    def add_weights_animation(self, node: int, times: np.ndarray, weights: np.ndarray, name: str = "morph"):
        """Animate ``node``'s morph weights: ``weights`` ``(len(times), n_targets)``, linear interpolation."""
        inp = self.accessor(np.asarray(times, dtype=np.float32), "SCALAR", None, minmax=True)
        out = self.accessor(np.asarray(weights, dtype=np.float32).reshape(-1), "SCALAR", None)
        anim = {"name": name, "samplers": [{"input": inp, "output": out, "interpolation": "LINEAR"}],
                "channels": [{"sampler": 0, "target": {"node": node, "path": "weights"}}]}
        self.doc.setdefault("animations", []).append(anim)

    def write(self, path) -> None:
        while len(self.blob) % 4:
            self.blob.append(0)
        self.doc["buffers"] = [{"byteLength": len(self.blob)}]
        js = json.dumps(self.doc, separators=(",", ":")).encode()
        js += b" " * (-len(js) % 4)
        total = 12 + 8 + len(js) + 8 + len(self.blob)
        with open(path, "wb") as fh:
            fh.write(struct.pack("<4sII", b"glTF", 2, total))
            fh.write(struct.pack("<I4s", len(js), b"JSON") + js)
            fh.write(struct.pack("<I4s", len(self.blob), b"BIN\x00") + bytes(self.blob))
