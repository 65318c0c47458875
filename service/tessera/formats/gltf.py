"""glTF 2.0 (``.gltf`` with its ``.bin`` and images, or one ``.glb``) as Tessera scene
pieces: the triangle primitives of the default scene as part meshes, the node hierarchy
composed into each part's matrix, the metallic-roughness materials mapped to Phong, the
first camera and the KHR_lights_punctual lights. Every rule is in
docs/scene-format-notes.md ("glTF 2.0").

Library choice: **pygltflib** reads the JSON and the GLB container into typed objects
(with extensions kept as plain dicts), and does nothing else: the accessor decode is done
here, with NumPy, because every refusal must name the file, the element and the rule, and
every count must be bounded by the bytes actually present (a header may claim anything).
trimesh (the other candidate) flattens the file into its own scene graph and materials,
merges or drops what it does not model, costs 80 ms to import and raises its own errors;
the tests use trimesh as the *independent* loader and ray caster the renders are checked
against.

A file is read once per process and its parts decoded on first use (scene/meshes.py keeps
the decoded file in its cache, keyed by the file's identity).
"""

from __future__ import annotations

import base64
import math
import posixpath
import threading
import urllib.parse
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import FieldError, LimitError, SceneError
from ..scene.meshio import MAX_MESH_FILE_BYTES, MeshData

SUFFIXES = (".gltf", ".glb")

# Component types and element sizes of the glTF 2.0 core (3.6.2.2).
_COMPONENTS = {
    5120: np.dtype("<i1"),
    5121: np.dtype("<u1"),
    5122: np.dtype("<i2"),
    5123: np.dtype("<u2"),
    5125: np.dtype("<u4"),
    5126: np.dtype("<f4"),
}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_MODES = {
    0: "POINTS",
    1: "LINES",
    2: "LINE_LOOP",
    3: "LINE_STRIP",
    4: "TRIANGLES",
    5: "TRIANGLE_STRIP",
    6: "TRIANGLE_FAN",
}
_WRAP = {10497: "REPEAT", 33071: "CLAMP_TO_EDGE", 33648: "MIRRORED_REPEAT"}
_NEAREST = (9728, 9984, 9986)  # NEAREST, NEAREST_MIPMAP_NEAREST, NEAREST_MIPMAP_LINEAR

# Extensions whose meaning is read here; any other one in extensionsRequired is refused.
SUPPORTED_EXTENSIONS = frozenset(
    {"KHR_mesh_quantization", "EXT_mesh_gpu_instancing", "KHR_lights_punctual"}
)

MAX_SHININESS = 1000.0  # the Phong exponent of a roughness-0 material (see _phong)
MAX_NODE_DEPTH = 256  # a deeper hierarchy is refused (cycles are refused too)


def is_gltf(file: str) -> bool:
    return file.lower().endswith(SUFFIXES)


def _fail(where: str, name: str, element: str, rule: str) -> SceneError:
    """The refusal: ``where`` (the JSON path), the file, the glTF element, the rule."""
    at = f" {element}" if element else ""
    return SceneError([FieldError(where, f"{name}{at}: {rule}")])


# --------------------------------------------------------------------------- the file


@dataclass
class GltfFile:
    """One glTF document with its buffers; parts decoded on demand (thread-safe)."""

    path: Path
    name: str
    doc: object  # pygltflib.GLTF2
    buffers: list[bytes | None]
    where: str
    external: bool = True  # may a uri name a file beside it (not for uploaded assets)
    _parts: dict[str, MeshData] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def fail(self, element: str, rule: str) -> SceneError:
        return _fail(self.where, self.name, element, rule)

    # ---- buffers and accessors

    def buffer(self, i: int) -> bytes:
        bufs = self.doc.buffers or []
        if not 0 <= i < len(bufs):
            raise self.fail(f"buffers[{i}]", "no such buffer")
        if self.buffers[i] is None:
            b = bufs[i]
            if b.uri is None:
                blob = self.doc.binary_blob() if i == 0 else None
                if blob is None:
                    raise self.fail(f"buffers[{i}]", "has no uri and the file has no GLB BIN chunk")
                data = bytes(blob)
            else:
                data = self.uri_bytes(b.uri, f"buffers[{i}].uri")
            declared = int(b.byteLength or 0)
            if len(data) < declared:
                raise self.fail(
                    f"buffers[{i}]",
                    f"byteLength is {declared} but only {len(data)} bytes are present",
                )
            self.buffers[i] = data[:declared] if declared else data
        return self.buffers[i]  # type: ignore[return-value]

    def uri_bytes(self, uri: str, element: str) -> bytes:
        """The bytes a uri names: a data: URI, or a file inside the glTF's own folder."""
        if uri.startswith("data:"):
            head, sep, payload = uri.partition(",")
            if not sep or not head.endswith(";base64"):
                raise self.fail(element, "a data: URI must be base64 (data:...;base64,...)")
            try:
                return base64.b64decode(payload, validate=True)
            except ValueError:
                raise self.fail(element, "the data: URI is not valid base64") from None
        if not self.external:
            raise self.fail(element, "an uploaded asset is one file: its uris must be data: URIs")
        rel = self.relative_uri(uri, element)
        p = self.path.parent / rel
        try:
            size = p.stat().st_size
            if size > MAX_MESH_FILE_BYTES:
                raise self.fail(element, f"{rel} is larger than {MAX_MESH_FILE_BYTES} bytes")
            return p.read_bytes()
        except OSError as e:
            raise self.fail(element, f"cannot read {rel}: {e.strerror or e}") from None

    def relative_uri(self, uri: str, element: str) -> str:
        """A relative uri as a path inside the glTF's folder (URI-decoded), refusing an
        absolute one, a scheme, '..' and anything that resolves outside the folder."""
        rel = urllib.parse.unquote(uri)
        if "\0" in rel or "://" in rel or rel.startswith(("/", "\\")) or ":" in rel[:3]:
            raise self.fail(
                element, f"uri {uri!r} is not a relative path inside the asset's folder"
            )
        norm = posixpath.normpath(rel.replace("\\", "/"))
        if norm.startswith("..") or norm == ".":
            raise self.fail(element, f"uri {uri!r} resolves outside the asset's folder")
        root = self.path.parent.resolve()
        try:
            p = (root / norm).resolve()
        except (OSError, ValueError):
            raise self.fail(element, f"uri {uri!r} cannot be resolved") from None
        if root not in p.parents:
            raise self.fail(element, f"uri {uri!r} resolves outside the asset's folder")
        return norm

    def accessor(
        self, i: int, element: str, types: tuple[str, ...], components: tuple[int, ...]
    ) -> np.ndarray:
        """Accessor ``i`` as a float64 (count, width) array (int64 for SCALAR index data),
        normalised integers mapped to [0, 1] / [-1, 1]; every offset and count checked
        against the bytes present."""
        accs = self.doc.accessors or []
        if not isinstance(i, int) or not 0 <= i < len(accs):
            raise self.fail(element, f"accessor {i} does not exist ({len(accs)} accessors)")
        a = accs[i]
        el = f"accessors[{i}]"
        if a.type not in types:
            raise self.fail(el, f"type {a.type} where {element} needs {' or '.join(types)}")
        if a.componentType not in components:
            raise self.fail(
                el,
                f"componentType {a.componentType} is not allowed for {element} "
                f"(allowed: {', '.join(map(str, components))})",
            )
        if a.sparse is not None:
            raise self.fail(el, "sparse accessors are not read")
        dt = _COMPONENTS[a.componentType]
        width = _WIDTH[a.type]
        count = int(a.count or 0)
        if count < 1:
            raise self.fail(el, f"count must be at least 1, got {a.count}")
        if a.bufferView is None:
            raise self.fail(el, "an accessor without a bufferView (all zeros) is not read")
        views = self.doc.bufferViews or []
        if not 0 <= a.bufferView < len(views):
            raise self.fail(el, f"bufferView {a.bufferView} does not exist")
        v = views[a.bufferView]
        vel = f"bufferViews[{a.bufferView}]"
        buf = self.buffer(v.buffer)
        v_off, v_len = int(v.byteOffset or 0), int(v.byteLength or 0)
        if v_off < 0 or v_len < 0 or v_off + v_len > len(buf):
            raise self.fail(
                vel,
                f"bytes [{v_off}, {v_off + v_len}) lie outside buffer {v.buffer} "
                f"({len(buf)} bytes)",
            )
        elem = dt.itemsize * width
        stride = int(v.byteStride or 0) or elem
        a_off = int(a.byteOffset or 0)
        if stride < elem or a_off < 0 or a_off % dt.itemsize:
            raise self.fail(el, f"byteOffset {a_off} / byteStride {stride} do not fit {a.type}")
        need = a_off + stride * (count - 1) + elem
        if need > v_len:
            raise self.fail(
                el,
                f"count {count} x stride {stride} needs {need} bytes of bufferView "
                f"{a.bufferView}, which has {v_len}",
            )
        raw = np.frombuffer(buf, dtype=np.uint8, count=need, offset=v_off)
        if stride == elem:
            out = raw[a_off:].view(dt)[: count * width].reshape(count, width)
        else:
            rows = np.lib.stride_tricks.as_strided(
                raw[a_off:], shape=(count, elem), strides=(stride, 1)
            )
            out = np.ascontiguousarray(rows).view(dt).reshape(count, width)
        if a.type == "SCALAR" and dt.kind == "u" and not a.normalized:
            return out.astype(np.int64)
        vals = out.astype(np.float64)
        if a.normalized and dt.kind in "iu":
            mx = float(np.iinfo(dt).max)
            vals = np.maximum(vals / mx, -1.0) if dt.kind == "i" else vals / mx
        if not np.isfinite(vals).all():
            raise self.fail(el, "holds a NaN or infinite value")
        return vals

    # ---- primitives

    def primitive(self, m: int, p: int) -> MeshData:
        """Mesh ``m``'s primitive ``p`` as triangles (object space; v flipped to Tessera's
        bottom-up texture rows)."""
        key = f"{m}/{p}"
        with self._lock:
            hit = self._parts.get(key)
        if hit is not None:
            return hit
        data = self._decode_primitive(m, p)
        with self._lock:
            self._parts[key] = data
        return data

    def _decode_primitive(self, m: int, p: int) -> MeshData:
        meshes = self.doc.meshes or []
        if not 0 <= m < len(meshes) or not 0 <= p < len(meshes[m].primitives or []):
            raise self.fail(f"meshes[{m}].primitives[{p}]", "no such primitive")
        prim = meshes[m].primitives[p]
        el = f"meshes[{m}].primitives[{p}]"
        mode = 4 if prim.mode is None else prim.mode
        if mode not in (4, 5, 6):
            raise self.fail(
                el,
                f"mode {_MODES.get(mode, mode)} is not a triangle mode (only TRIANGLES, "
                "TRIANGLE_STRIP and TRIANGLE_FAN render)",
            )
        attrs = prim.attributes
        if attrs is None or attrs.POSITION is None:
            raise self.fail(el, "has no POSITION attribute")
        quant = (5120, 5121, 5122, 5123)  # KHR_mesh_quantization's integer types
        pos = self.accessor(attrs.POSITION, f"{el}.attributes.POSITION", ("VEC3",), (5126, *quant))
        n = len(pos)
        if prim.indices is not None:
            idx = self.accessor(prim.indices, f"{el}.indices", ("SCALAR",), (5121, 5123, 5125))
            idx = idx.reshape(-1)
            if len(idx) and int(idx.max()) >= n:
                raise self.fail(
                    f"accessors[{prim.indices}]",
                    f"index {int(idx.max())} is out of range ({el} has {n} vertices)",
                )
        else:
            idx = np.arange(n, dtype=np.int64)
        if mode == 4 and len(idx) % 3:
            raise self.fail(el, f"{len(idx)} indices in mode TRIANGLES is not a multiple of 3")
        faces = _triangles(idx, mode)
        if not len(faces):
            raise self.fail(el, f"has no triangles ({len(idx)} indices in mode {_MODES[mode]})")
        normals = uvs = None
        if attrs.NORMAL is not None:
            normals = self.accessor(
                attrs.NORMAL, f"{el}.attributes.NORMAL", ("VEC3",), (5126, 5120, 5122)
            )
            if len(normals) != n:
                raise self.fail(f"accessors[{attrs.NORMAL}]", f"NORMAL count != POSITION count {n}")
        uv_set = self.texcoord_set(prim.material)
        uv_acc = getattr(attrs, f"TEXCOORD_{uv_set}", None)
        if uv_acc is not None:
            uvs = self.accessor(
                uv_acc, f"{el}.attributes.TEXCOORD_{uv_set}", ("VEC2",), (5126, *quant)
            )
            if len(uvs) != n:
                raise self.fail(f"accessors[{uv_acc}]", f"TEXCOORD count != POSITION count {n}")
            uvs = np.stack([uvs[:, 0], 1.0 - uvs[:, 1]], axis=1)  # glTF's v runs top-down
        return MeshData(pos, faces, normals, uvs, f"{self.name} {el}")

    def texcoord_set(self, material: int | None) -> int:
        tex = self._base_texture(material)
        return int(tex.texCoord or 0) if tex is not None else 0

    def _base_texture(self, material: int | None):
        mats = self.doc.materials or []
        if material is None or not 0 <= material < len(mats):
            return None
        pbr = mats[material].pbrMetallicRoughness
        return None if pbr is None else pbr.baseColorTexture


def _triangles(idx: np.ndarray, mode: int) -> np.ndarray:
    """(t, 3) triangles of an index list in a triangle mode (3.7.2.1)."""
    if mode == 4:
        t = len(idx) // 3  # a count not a multiple of 3: refused by the caller
        return idx[: 3 * t].reshape(t, 3).astype(np.int64)
    k = np.arange(max(len(idx) - 2, 0))
    if mode == 5:  # strip: every other triangle reversed, so all wind the same way
        even = k % 2 == 0
        a = np.where(even, idx[k], idx[k + 1])
        b = np.where(even, idx[k + 1], idx[k])
        return np.stack([a, b, idx[k + 2]], axis=1).astype(np.int64)
    return np.stack([np.full(len(k), idx[0]), idx[k + 1], idx[k + 2]], axis=1).astype(np.int64)


def read_gltf(path: Path, where: str, *, external: bool = True) -> GltfFile:
    """Parse a .gltf/.glb file (its buffers are read when an accessor needs them);
    ``external=False`` refuses uris that name other files (an uploaded asset)."""
    import pygltflib

    name = path.name
    try:
        size = path.stat().st_size
    except OSError as e:
        raise _fail(where, name, "", f"cannot read: {e.strerror or e}") from None
    if size > MAX_MESH_FILE_BYTES:
        raise _fail(where, name, "", f"the file is larger than {MAX_MESH_FILE_BYTES} bytes")
    try:
        with open(path, "rb") as f:
            magic = f.read(4)
        if magic == b"glTF":
            doc = pygltflib.GLTF2().load_binary(str(path))
        else:
            doc = pygltflib.GLTF2().load_json(str(path))
    except Exception as e:  # pygltflib raises whatever its JSON/struct decoding raised
        raise _fail(where, name, "", f"not a readable glTF 2.0 file ({type(e).__name__})") from None
    if doc is None:
        raise _fail(where, name, "", "not a readable glTF 2.0 file")
    version = str(getattr(doc.asset, "version", "") or "")
    if not version.startswith("2."):
        raise _fail(where, name, "asset.version", f"{version!r} is not glTF 2.x")
    for ext in doc.extensionsRequired or []:
        if ext not in SUPPORTED_EXTENSIONS:
            raise _fail(
                where, name, "extensionsRequired", f"extension {ext} is required and not read"
            )
    return GltfFile(path, name, doc, [None] * len(doc.buffers or []), where, external)


# --------------------------------------------------------------------------- nodes


def _quat_matrix(q) -> np.ndarray:
    x, y, z, w = (float(c) for c in q)
    n = math.sqrt(x * x + y * y + z * z + w * w) or 1.0
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _trs(t, r, s) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = _quat_matrix(r if r is not None else (0, 0, 0, 1)) * np.asarray(
        s if s is not None else (1, 1, 1), dtype=np.float64
    )
    if t is not None:
        m[:3, 3] = t
    return m


def node_matrix(g: GltfFile, i: int) -> np.ndarray:
    node = g.doc.nodes[i]
    if node.matrix is not None:
        if len(node.matrix) != 16:
            raise g.fail(f"nodes[{i}].matrix", "must have 16 numbers")
        m = np.asarray(node.matrix, dtype=np.float64).reshape(4, 4).T  # column-major
        if not np.allclose(m[3], (0, 0, 0, 1), atol=1e-6) or not np.isfinite(m).all():
            raise g.fail(f"nodes[{i}].matrix", "must be a finite affine matrix")
        m[3] = (0, 0, 0, 1)
        return m
    return _trs(node.translation, node.rotation, node.scale)


def scene_nodes(g: GltfFile) -> list[tuple[int, np.ndarray]]:
    """(node, world matrix) for every node of the default scene (``scene``, else the
    first), depth first, parents before children."""
    scenes = g.doc.scenes or []
    if not scenes:
        raise g.fail("scenes", "the file has no scene to render")
    k = g.doc.scene if g.doc.scene is not None else 0
    if not 0 <= k < len(scenes):
        raise g.fail("scene", f"scene {k} does not exist")
    nodes = g.doc.nodes or []
    out: list[tuple[int, np.ndarray]] = []
    seen: set[int] = set()
    stack = [(int(n), np.eye(4), 0) for n in reversed(scenes[k].nodes or [])]
    while stack:
        i, parent, depth = stack.pop()
        if not 0 <= i < len(nodes):
            raise g.fail(f"scenes[{k}]", f"node {i} does not exist")
        if i in seen:
            raise g.fail(f"nodes[{i}]", "is reached twice (a node has one parent, no cycles)")
        if depth > MAX_NODE_DEPTH:
            raise g.fail(f"nodes[{i}]", f"the hierarchy is deeper than {MAX_NODE_DEPTH}")
        seen.add(i)
        world = parent @ node_matrix(g, i)
        out.append((i, world))
        for c in reversed(nodes[i].children or []):
            stack.append((int(c), world, depth + 1))
    return out


def _instances(g: GltfFile, i: int) -> np.ndarray | None:
    """EXT_mesh_gpu_instancing: (k, 4, 4) instance matrices of node ``i`` (None without)."""
    ext = (g.doc.nodes[i].extensions or {}).get("EXT_mesh_gpu_instancing")
    if not ext:
        return None
    attrs = ext.get("attributes") or {}
    el = f"nodes[{i}].extensions.EXT_mesh_gpu_instancing"
    cols = {}
    for key, width in (("TRANSLATION", "VEC3"), ("ROTATION", "VEC4"), ("SCALE", "VEC3")):
        if key in attrs:
            comps = (5126,) if key != "ROTATION" else (5126, 5120, 5122)
            cols[key] = g.accessor(attrs[key], f"{el}.{key}", (width,), comps)
    if not cols:
        raise g.fail(el, "has no TRANSLATION, ROTATION or SCALE attribute")
    counts = {len(v) for v in cols.values()}
    if len(counts) != 1:
        raise g.fail(el, "its attributes have different counts")
    k = counts.pop()
    t = cols.get("TRANSLATION", np.zeros((k, 3)))
    r = cols.get("ROTATION", np.tile([0.0, 0.0, 0.0, 1.0], (k, 1)))
    s = cols.get("SCALE", np.ones((k, 3)))
    out = np.empty((k, 4, 4))
    for j in range(k):
        out[j] = _trs(t[j], r[j], s[j])
    return out


# --------------------------------------------------------------------------- materials


def _phong(base: np.ndarray, metallic: float, roughness: float) -> dict:
    """The Phong terms of a metallic-roughness material (docs/scene-format-notes.md):
    diffuse = base (1 - metallic); specular = F0 = 0.04 (1 - metallic) + base metallic;
    shininess = (2 / alpha^2 - 2) / 4 with alpha = roughness^2 (the Blinn-Phong exponent
    equivalent to that roughness, a quarter of it for Phong's reflection-vector lobe),
    clamped to [1, MAX_SHININESS]; reflective = F0 (1 - roughness)."""
    m = min(max(metallic, 0.0), 1.0)
    r = min(max(roughness, 0.0), 1.0)
    f0 = 0.04 * (1.0 - m) + base * m
    alpha2 = (r * r) ** 2
    shin = MAX_SHININESS if alpha2 <= 0 else (2.0 / alpha2 - 2.0) / 4.0
    return {
        "diffuse": (base * (1.0 - m)).tolist(),
        "specular": f0.tolist(),
        "shininess": float(min(max(shin, 1.0), MAX_SHININESS)),
        "reflective": (f0 * (1.0 - r)).tolist(),
    }


def _png_has_alpha(data: bytes) -> bool:
    """Whether a PNG stores alpha (colour type 4 or 6, or a tRNS chunk)."""
    if data[:8] != b"\x89PNG\r\n\x1a\n" or len(data) < 33:
        return False
    if data[25] in (4, 6):
        return True
    return b"tRNS" in data[: data.find(b"IDAT")] if b"IDAT" in data else False


@dataclass
class Expansion:
    """What one glTF mesh object becomes: its objects, and the materials and textures
    they name (keys prefixed by the file so two files never clash)."""

    objects: list[dict]
    materials: dict[str, dict]
    textures: dict[str, dict]
    notes: list[str]


class _Materials:
    def __init__(self, g: GltfFile, file: str, base_rel: str):
        self.g, self.file, self.base_rel = g, file, base_rel
        self.materials: dict[str, dict] = {}
        self.textures: dict[str, dict] = {}
        self.notes: list[str] = []
        self._keys: dict[int, str | None] = {}
        self._clamps: dict[int, list[tuple[str, int, str]]] = {}  # per material: non-REPEAT

    def note(self, text: str) -> None:
        if text not in self.notes:
            self.notes.append(text)

    def key(self, k: int | None, uvs: np.ndarray | None) -> str | None:
        """The scene material name of glTF material ``k`` (None: Tessera's default; the
        string ``"cut"`` is never returned: see :meth:`cut`)."""
        if k is None:
            return None
        if k not in self._keys:
            self._keys[k] = self._make(k)
        for element, c, mode in self._clamps.get(k, ()):  # every primitive's texcoords
            if uvs is not None and (uvs[:, c].min() < 0.0 or uvs[:, c].max() > 1.0):
                raise self.g.fail(
                    element,
                    f"{mode} with texcoords outside [0, 1] is not rendered (Tessera "
                    "textures repeat)",
                )
        return self._keys[k]

    def cut(self, k: int | None) -> bool:
        """MASK whose base alpha is below the cutoff: nothing of the primitive shows."""
        if k is None:
            return False
        mat = self.g.doc.materials[k]
        if (mat.alphaMode or "OPAQUE") != "MASK":
            return False
        pbr = mat.pbrMetallicRoughness
        alpha = float((pbr.baseColorFactor or [1, 1, 1, 1])[3]) if pbr else 1.0
        cutoff = 0.5 if mat.alphaCutoff is None else float(mat.alphaCutoff)
        return alpha < cutoff

    def _make(self, k: int) -> str:
        g = self.g
        mats = g.doc.materials or []
        if not 0 <= k < len(mats):
            raise g.fail("materials", f"material {k} does not exist")
        mat = mats[k]
        el = f"materials[{k}]"
        pbr = mat.pbrMetallicRoughness
        factor = np.asarray(
            (pbr.baseColorFactor if pbr and pbr.baseColorFactor else [1, 1, 1, 1]), float
        )
        if factor.shape != (4,) or not np.isfinite(factor).all():
            raise g.fail(f"{el}.pbrMetallicRoughness.baseColorFactor", "must be 4 numbers")
        factor = np.clip(factor, 0.0, 1.0)
        metallic = 1.0 if pbr is None or pbr.metallicFactor is None else float(pbr.metallicFactor)
        rough = 1.0 if pbr is None or pbr.roughnessFactor is None else float(pbr.roughnessFactor)
        out = _phong(factor[:3], metallic, rough)
        mode = mat.alphaMode or "OPAQUE"
        if mode not in ("OPAQUE", "MASK", "BLEND"):
            raise g.fail(f"{el}.alphaMode", f"{mode!r} is not OPAQUE, MASK or BLEND")
        tex = pbr.baseColorTexture if pbr else None
        if tex is not None:
            out["texture"] = self._texture(k, tex.index, el, mode)
            out["diffuse"] = (np.ones(3) * (1.0 - min(max(metallic, 0), 1))).tolist()
            if not np.allclose(factor[:3], 1.0):
                self.note(
                    f"{g.name} {el}: baseColorFactor with a baseColorTexture: the texel "
                    "is the diffuse colour (the factor's rgb is not multiplied in)"
                )
        if mode == "BLEND":  # "over" compositing: alpha of the local colour, 1 - alpha behind
            a = float(factor[3])
            out["diffuse"] = (np.asarray(out["diffuse"]) * a).tolist()
            out["specular"] = (np.asarray(out["specular"]) * a).tolist()
            out["reflective"] = (np.asarray(out["reflective"]) * a).tolist()
            out["transparent"] = [1.0 - a] * 3
            out["ior"] = 1.0
        if any(float(c) > 0 for c in (mat.emissiveFactor or [])) or mat.emissiveTexture:
            self.note(f"{g.name} {el}: emissive is not rendered (Phong has no emission term)")
        for what in ("normalTexture", "occlusionTexture"):
            if getattr(mat, what, None) is not None:
                self.note(f"{g.name} {el}: {what} is not used")
        if pbr is not None and pbr.metallicRoughnessTexture is not None:
            self.note(f"{g.name} {el}: metallicRoughnessTexture is not used (factors only)")
        key = f"{self.file}#material{k}" + (f" {mat.name}" if mat.name else "")
        self.materials[key] = out
        return key

    def _texture(self, k: int, t: int, el: str, mode: str) -> dict:
        g = self.g
        texs = g.doc.textures or []
        if not isinstance(t, int) or not 0 <= t < len(texs):
            raise g.fail(
                f"{el}.pbrMetallicRoughness.baseColorTexture", f"texture {t} does not exist"
            )
        tx = texs[t]
        if tx.source is None:
            raise g.fail(f"textures[{t}]", "has no source image (extension images are not read)")
        sampler = None
        if tx.sampler is not None:
            samplers = g.doc.samplers or []
            if not 0 <= tx.sampler < len(samplers):
                raise g.fail(f"textures[{t}]", f"sampler {tx.sampler} does not exist")
            sampler = samplers[tx.sampler]
        for axis, wrap in (
            ("wrapS", sampler.wrapS if sampler else None),
            ("wrapT", sampler.wrapT if sampler else None),
        ):
            w = 10497 if wrap is None else wrap
            if w == 10497:
                continue
            if w not in _WRAP:
                raise g.fail(f"samplers[{tx.sampler}].{axis}", f"{w} is not a glTF wrap mode")
            c = 0 if axis == "wrapS" else 1
            self._clamps.setdefault(k, []).append((f"samplers[{tx.sampler}].{axis}", c, _WRAP[w]))
        image_key, data = self._image(tx.source)
        if mode in ("MASK", "BLEND") and data is not None and _png_has_alpha(data):
            raise g.fail(
                f"{el}.alphaMode",
                f"{mode} with a base colour texture that has an alpha channel (images[{tx.source}]) "
                "is not rendered: Tessera's materials have no per-texel alpha",
            )
        nearest = sampler is not None and sampler.magFilter in _NEAREST
        return {"image": image_key, "filter": "nearest" if nearest else "bilinear"}

    def _image(self, k: int) -> tuple[str, bytes | None]:
        g = self.g
        imgs = g.doc.images or []
        if not 0 <= k < len(imgs):
            raise g.fail("images", f"image {k} does not exist")
        img = imgs[k]
        key = f"{self.file}#image{k}"
        el = f"images[{k}]"
        if img.bufferView is not None or (img.uri or "").startswith("data:"):
            if img.bufferView is not None:
                views = g.doc.bufferViews or []
                if not 0 <= img.bufferView < len(views):
                    raise g.fail(el, f"bufferView {img.bufferView} does not exist")
                v = views[img.bufferView]
                buf = g.buffer(v.buffer)
                lo, n = int(v.byteOffset or 0), int(v.byteLength or 0)
                if lo + n > len(buf):
                    raise g.fail(f"bufferViews[{img.bufferView}]", "lies outside its buffer")
                data = buf[lo : lo + n]
            else:
                data = g.uri_bytes(img.uri, f"{el}.uri")
            _check_image(g, el, data)
            if key not in self.textures:
                self.textures[key] = {"data": base64.b64encode(data).decode("ascii")}
            return key, data
        if img.uri is None:
            raise g.fail(el, "has neither uri nor bufferView")
        if not g.external:
            raise g.fail(f"{el}.uri", "an uploaded asset is one file: its uris must be data: URIs")
        rel = g.relative_uri(img.uri, f"{el}.uri")
        path = posixpath.join(self.base_rel, rel) if self.base_rel else rel
        try:
            with open(g.path.parent / rel, "rb") as f:
                head = f.read(64)
        except OSError as e:
            raise g.fail(f"{el}.uri", f"cannot read {rel}: {e.strerror or e}") from None
        _check_image(g, el, head)
        self.textures[key] = {"path": path}
        return key, head


def _check_image(g: GltfFile, el: str, data: bytes) -> None:
    if data[:8] != b"\x89PNG\r\n\x1a\n" and data[:3] != b"\xff\xd8\xff":
        raise g.fail(el, "is not a PNG or JPEG image (the glTF 2.0 core image formats)")


# --------------------------------------------------------------------------- expansion


def expand(g: GltfFile, obj: dict, file: str, *, max_parts: int | None = None) -> Expansion:
    """The objects one ``{"type": "mesh", "file": ...}`` object becomes: a group with the
    object's transform holding one mesh per (node, primitive) of the default scene, each
    with its node's world matrix and its material (the object's own ``material``, when it
    has one, overrides the file's). More than ``max_parts`` meshes is a LimitError, raised
    before the rest is decoded."""
    base_rel = posixpath.dirname(file.replace("\\", "/"))
    mats = _Materials(g, file, base_rel)
    override = obj.get("material")
    children: list[dict] = []
    meshes = g.doc.meshes or []
    for i, world in scene_nodes(g):
        node = g.doc.nodes[i]
        if node.mesh is None:
            continue
        if not 0 <= node.mesh < len(meshes):
            raise g.fail(f"nodes[{i}].mesh", f"mesh {node.mesh} does not exist")
        inst = _instances(g, i)
        worlds = [world] if inst is None else [world @ m for m in inst]
        for p, prim in enumerate(meshes[node.mesh].primitives or []):
            data = g.primitive(node.mesh, p)
            if override is None and mats.cut(prim.material):
                mats.note(f"{g.name} materials[{prim.material}]: MASK below its cutoff: not drawn")
                continue
            material = override if override is not None else mats.key(prim.material, data.uvs)
            for w in worlds:
                if _singular(w):
                    mats.note(f"{g.name} nodes[{i}]: a zero or singular scale: not drawn")
                    continue
                child = {
                    "type": "mesh",
                    "file": file,
                    "part": f"mesh/{node.mesh}/primitive/{p}",
                    "smooth": data.normals is not None,
                    "closed": bool(obj.get("closed", False)),
                }
                if not np.allclose(w, np.eye(4), rtol=0, atol=1e-12):
                    child["transform"] = [{"matrix": w.tolist()}]
                if material is not None:
                    child["material"] = material
                children.append(child)
                if max_parts is not None and len(children) > max_parts:
                    raise LimitError(
                        [
                            FieldError(
                                g.where,
                                f"{g.name}: its default scene draws more than {max_parts} "
                                "meshes (this server's limit on objects)",
                            )
                        ]
                    )
    if not children:
        raise g.fail(f"scenes[{g.doc.scene or 0}]", "draws no triangles")
    group = {"type": "group", "transform": obj.get("transform") or [], "children": children}
    return Expansion([group], mats.materials, mats.textures, mats.notes)


def _singular(m: np.ndarray) -> bool:
    a = m[:3, :3]
    det = abs(float(np.linalg.det(a)))
    scale = float(np.prod(np.linalg.norm(a, axis=0)))
    return scale == 0.0 or det < 1e-12 * scale


def part_mesh(g: GltfFile, part: str, where: str) -> MeshData:
    """The MeshData of ``part`` ("mesh/M/primitive/P")."""
    bits = part.split("/")
    if len(bits) != 4 or bits[0] != "mesh" or bits[2] != "primitive":
        raise SceneError([FieldError(where, f"{part!r} is not 'mesh/M/primitive/P'")])
    try:
        m, p = int(bits[1]), int(bits[3])
    except ValueError:
        raise SceneError([FieldError(where, f"{part!r} is not 'mesh/M/primitive/P'")]) from None
    return g.primitive(m, p)


# --------------------------------------------------------------------------- camera, lights


def first_camera(g: GltfFile, width: int) -> tuple[dict, tuple[int, int]] | None:
    """The scene's first perspective camera node as a Tessera camera, with the image size
    its aspect ratio implies (``width`` wide); None when there is none."""
    cams = g.doc.cameras or []
    for i, world in scene_nodes(g):
        c = g.doc.nodes[i].camera
        if c is None or not 0 <= c < len(cams) or cams[c].type != "perspective":
            continue
        persp = cams[c].perspective
        eye = world @ np.array([0, 0, 0, 1.0])
        ahead = world @ np.array([0, 0, -1, 1.0])
        up = world[:3, :3] @ np.array([0, 1.0, 0])
        fov = math.degrees(float(persp.yfov))
        aspect = float(persp.aspectRatio or 0) or 4 / 3
        height = max(1, round(width / aspect))
        return {
            "eye": eye[:3].tolist(),
            "look_at": ahead[:3].tolist(),
            "up": up.tolist(),
            "fov_y": min(max(fov, 1.0), 170.0),
        }, (width, height)
    return None


def punctual_lights(g: GltfFile) -> list[dict]:
    """KHR_lights_punctual lights of the scene's nodes as Tessera lights (intensity / pi,
    point and spot with inverse-square attenuation; docs/scene-format-notes.md)."""
    ext = (g.doc.extensions or {}).get("KHR_lights_punctual") or {}
    lights = ext.get("lights") or []
    out: list[dict] = []
    for i, world in scene_nodes(g):
        ref = ((g.doc.nodes[i].extensions or {}).get("KHR_lights_punctual") or {}).get("light")
        if ref is None:
            continue
        if not isinstance(ref, int) or not 0 <= ref < len(lights):
            raise g.fail(
                f"nodes[{i}].extensions.KHR_lights_punctual", f"light {ref} does not exist"
            )
        li = lights[ref]
        colour = np.clip(np.asarray(li.get("color", [1, 1, 1]), float), 0, None)
        colour = (colour * float(li.get("intensity", 1.0)) / math.pi).tolist()
        pos = (world @ np.array([0, 0, 0, 1.0]))[:3].tolist()
        d = world[:3, :3] @ np.array([0, 0, -1.0])
        kind = li.get("type")
        if kind == "directional":
            out.append({"type": "directional", "direction": d.tolist(), "color": colour})
        elif kind == "point":
            out.append(
                {"type": "point", "position": pos, "color": colour, "attenuation": [0, 0, 1]}
            )
        elif kind == "spot":
            spot = li.get("spot") or {}
            outer = math.degrees(float(spot.get("outerConeAngle", math.pi / 4)))
            inner = math.degrees(float(spot.get("innerConeAngle", 0.0)))
            outer = min(max(outer, 0.01), 90.0)
            out.append(
                {
                    "type": "spot",
                    "position": pos,
                    "direction": d.tolist(),
                    "color": colour,
                    "attenuation": [0, 0, 1],
                    "angle": outer,
                    "penumbra": min(max(outer - inner, 0.0), outer),
                }
            )
        else:
            raise g.fail(f"extensions.KHR_lights_punctual.lights[{ref}]", f"type {kind!r} unknown")
    return out
