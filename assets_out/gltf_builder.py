"""A small glTF 2.0 binary (.glb) builder and reader.

trimesh can write textured meshes but not animations, so the exporters build glTF JSON and one
binary buffer here by hand. Only what the exporters need: accessors over one buffer, PNG images
stored in the buffer, materials, meshes, nodes, cameras, animations, one scene. The reader is the
inverse used by tests and tools (it does not support external URIs or sparse accessors).

Axes are the caller's business (glTF is Y up: see :mod:`assets_out.axes`).
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field

import numpy as np

GLB_MAGIC = 0x46546C67  # b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942

ARRAY_BUFFER = 34962
ELEMENT_ARRAY_BUFFER = 34963

# componentType codes and the numpy dtypes they store (little-endian).
_COMPONENT = {np.dtype(np.float32): 5126, np.dtype(np.uint32): 5125, np.dtype(np.uint16): 5123,
              np.dtype(np.uint8): 5121, np.dtype(np.int16): 5122, np.dtype(np.int8): 5120}
_DTYPE = {v: k for k, v in _COMPONENT.items()}
_TYPE_BY_WIDTH = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4", 16: "MAT4"}
_WIDTH_BY_TYPE = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def _pad4(data: bytes, fill: bytes = b"\x00") -> bytes:
    return data + fill * (-len(data) % 4)


@dataclass
class GltfBuilder:
    """Accumulates a glTF document; call the ``add_*`` methods, then :meth:`to_glb`.

    A builder (mutable by design): each ``add_*`` returns the index of what it added.
    """

    generator: str = "permo-capture"
    """Written to ``asset.generator``."""
    asset_extras: dict = field(default_factory=dict)
    """Written to ``asset.extras`` (JSON-serialisable metadata)."""
    doc: dict = field(init=False)
    _bin: bytearray = field(init=False, default_factory=bytearray)

    def __post_init__(self) -> None:
        asset = {"version": "2.0", "generator": self.generator}
        if self.asset_extras:
            asset["extras"] = self.asset_extras
        self.doc = {"asset": asset, "buffers": [], "bufferViews": [], "accessors": []}

    def _append(self, key: str, item: dict) -> int:
        self.doc.setdefault(key, []).append(item)
        return len(self.doc[key]) - 1

    def _buffer_view(self, data: bytes, target: int | None = None) -> int:
        # Every view starts 4-byte aligned, which satisfies all component types used here.
        self._bin.extend(b"\x00" * (-len(self._bin) % 4))
        view = {"buffer": 0, "byteOffset": len(self._bin), "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self._bin.extend(data)
        return self._append("bufferViews", view)

    def add_accessor(self, array: np.ndarray, target: int | None = None, minmax: bool = False) -> int:
        """Store ``array`` ((N,) or (N, k), a supported dtype) and return its accessor index.

        ``minmax`` writes per-component min/max, which glTF requires for POSITION and for
        animation inputs.
        """
        a = np.ascontiguousarray(array)
        if a.dtype not in _COMPONENT:
            raise TypeError(f"unsupported accessor dtype {a.dtype}")
        width = 1 if a.ndim == 1 else int(np.prod(a.shape[1:]))
        flat = a.reshape(len(a), width)
        acc = {"bufferView": self._buffer_view(a.astype(a.dtype.newbyteorder("<")).tobytes(), target),
               "componentType": _COMPONENT[a.dtype], "count": len(a), "type": _TYPE_BY_WIDTH[width]}
        if minmax:
            cast = float if a.dtype.kind == "f" else int
            acc["min"] = [cast(v) for v in flat.min(axis=0)]
            acc["max"] = [cast(v) for v in flat.max(axis=0)]
        return self._append("accessors", acc)

    def add_image_png(self, png: bytes, name: str = "") -> int:
        """Embed PNG bytes in the buffer; return the image index."""
        img = {"bufferView": self._buffer_view(png), "mimeType": "image/png"}
        if name:
            img["name"] = name
        return self._append("images", img)

    def add_texture(self, image: int) -> int:
        """A texture of ``image`` with a linear, clamp-to-edge sampler (atlas charts must not wrap)."""
        if not self.doc.get("samplers"):
            self._append("samplers", {"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071})
        return self._append("textures", {"sampler": 0, "source": image})

    def add_material(self, material: dict) -> int:
        return self._append("materials", material)

    def add_mesh(self, mesh: dict) -> int:
        return self._append("meshes", mesh)

    def add_camera(self, camera: dict) -> int:
        return self._append("cameras", camera)

    def add_node(self, node: dict, parent: int | None = None) -> int:
        """Add a node; with ``parent`` it becomes that node's child."""
        index = self._append("nodes", node)
        if parent is not None:
            self.doc["nodes"][parent].setdefault("children", []).append(index)
        return index

    def add_scene(self, nodes: list[int], name: str = "Scene") -> int:
        index = self._append("scenes", {"name": name, "nodes": list(nodes)})
        self.doc.setdefault("scene", index)
        return index

    def add_animation(self, name: str, channels: list[tuple[int, str, np.ndarray, np.ndarray, str]]) -> int:
        """One animation from (node, path, times (K,), values (K, k), interpolation) channels.

        ``path`` is 'translation', 'rotation' (xyzw) or 'scale'; ``interpolation`` 'LINEAR' or 'STEP'.
        Channels with identical time arrays share one input accessor.
        """
        samplers, chans, inputs = [], [], {}
        for node, path, times, values, interp in channels:
            t = np.asarray(times, dtype=np.float32)
            key = t.tobytes()
            if key not in inputs:
                inputs[key] = self.add_accessor(t, minmax=True)
            out = self.add_accessor(np.asarray(values, dtype=np.float32))
            samplers.append({"input": inputs[key], "output": out, "interpolation": interp})
            chans.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": path}})
        return self._append("animations", {"name": name, "samplers": samplers, "channels": chans})

    def to_glb(self) -> bytes:
        """Serialise to GLB bytes (JSON chunk + BIN chunk)."""
        doc = {k: v for k, v in self.doc.items() if v != []}
        if self._bin:
            doc["buffers"] = [{"byteLength": len(self._bin)}]
        js = _pad4(json.dumps(doc, separators=(",", ":")).encode("utf-8"), b" ")
        chunks = struct.pack("<II", len(js), CHUNK_JSON) + js
        if self._bin:
            binary = _pad4(bytes(self._bin))
            chunks += struct.pack("<II", len(binary), CHUNK_BIN) + binary
        return struct.pack("<III", GLB_MAGIC, 2, 12 + len(chunks)) + chunks


def read_glb(data: bytes) -> tuple[dict, bytes]:
    """Split GLB bytes into (glTF JSON document, BIN chunk bytes). Raises ValueError if malformed."""
    if len(data) < 20:
        raise ValueError("not a GLB file: too short")
    magic, version, length = struct.unpack_from("<III", data, 0)
    if magic != GLB_MAGIC or version != 2 or length != len(data):
        raise ValueError("not a glTF 2.0 binary (bad header)")
    offset, doc, binary = 12, None, b""
    while offset < length:
        clen, ctype = struct.unpack_from("<II", data, offset)
        chunk = data[offset + 8: offset + 8 + clen]
        if ctype == CHUNK_JSON:
            doc = json.loads(chunk.decode("utf-8"))
        elif ctype == CHUNK_BIN:
            binary = chunk
        offset += 8 + clen
    if doc is None:
        raise ValueError("GLB has no JSON chunk")
    return doc, binary


def read_accessor(doc: dict, binary: bytes, index: int) -> np.ndarray:
    """Accessor ``index`` as a numpy array ((N,) for SCALAR, else (N, k)); tightly packed views only."""
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    dtype = _DTYPE[acc["componentType"]].newbyteorder("<")
    width = _WIDTH_BY_TYPE[acc["type"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    a = np.frombuffer(binary, dtype=dtype, count=acc["count"] * width, offset=start)
    return a.reshape(acc["count"]) if width == 1 else a.reshape(acc["count"], width)


def read_view_bytes(doc: dict, binary: bytes, view_index: int) -> bytes:
    """Raw bytes of a buffer view (e.g. an embedded PNG)."""
    view = doc["bufferViews"][view_index]
    start = view.get("byteOffset", 0)
    return binary[start: start + view["byteLength"]]
