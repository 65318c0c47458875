"""Uploaded assets, content-addressed: a mesh file (glTF binary .glb, OBJ, PLY) stored once
under the server's data folder and named in scenes as ``"file": "asset:sha256:<hex>"``.

Layout under ``<data_dir>/assets``:

* ``blobs/<hex>.<ext>``: the bytes, once for everyone (the name is their sha256, verified
  while they streamed in; the extension is the type found by content);
* ``owners/<tenant>/<hex>``: that a tenant uploaded them (the file holds the size): what
  its quota counts and what lets its scenes name the asset;
* ``tmp/``: uploads in progress, renamed into ``blobs/`` only when complete, verified and
  checked; anything else is deleted (an interrupted upload leaves nothing).

Access is checked where a request enters (:func:`check_access`, the API's routes): a scene
may name only assets its tenant uploaded, so the render, which may run later in another
process, resolves a name by digest alone (:func:`resolve`, the store's folder from the
``TESSERA_ASSET_STORE`` environment variable the server sets at startup, inherited by its
worker processes).
"""

from __future__ import annotations

import os
import re
import uuid
from dataclasses import dataclass
from pathlib import Path

from .errors import FieldError, SceneError

PREFIX = "asset:sha256:"
NAME = re.compile(r"asset:sha256:([0-9a-f]{64})")
BODY_NAME = re.compile(rb"asset:sha256:([0-9a-f]{64})")
HEX = re.compile(r"[0-9a-f]{64}")
ENV = "TESSERA_ASSET_STORE"
KINDS = (".glb", ".obj", ".ply")
_OBJ_KEYS = (b"v", b"vt", b"vn", b"vp", b"f", b"o", b"g", b"s", b"l", b"p", b"mtllib", b"usemtl")


def is_asset(name: str) -> bool:
    return name.startswith(PREFIX)


def sniff(head: bytes) -> str | None:
    """The asset type by content (its first bytes): .glb, .ply or .obj; None otherwise."""
    if head[:4] == b"glTF":
        return ".glb"
    if head[:3] == b"ply" and head[3:4] in (b"\n", b"\r"):
        return ".ply"
    if b"\0" in head:
        return None
    lines = [ln.strip() for ln in head.split(b"\n")[:-1] or head.split(b"\n")]
    words = [ln.split(None, 1)[0] for ln in lines if ln and not ln.startswith(b"#")]
    if words and all(w in _OBJ_KEYS for w in words) and b"v" in words:
        return ".obj"
    return None


def store_root() -> Path | None:
    root = os.environ.get(ENV)
    return Path(root) if root else None


def resolve(name: str, where: str) -> Path:
    """The stored file of ``asset:sha256:<hex>`` (SceneError naming it when unknown)."""
    m = NAME.fullmatch(name)
    if m is None:
        raise SceneError(
            [FieldError(where, f"{name!r} is not asset:sha256: and 64 lowercase hex digits")]
        )
    root = store_root()
    if root is None:
        raise SceneError(
            [FieldError(where, f"{name} names an uploaded asset: only a server resolves those")]
        )
    for ext in KINDS:
        p = root / "blobs" / f"{m.group(1)}{ext}"
        if p.is_file():
            return p
    raise SceneError([FieldError(where, f"unknown asset {name} (upload it first)")])


def known_digest(path: Path) -> str | None:
    """The sha256 of a stored asset's bytes (its name, verified when it was uploaded), or
    None for any other file."""
    root = store_root()
    if root is None or path.parent != root / "blobs":
        return None
    stem = path.name.split(".", 1)[0]
    return stem if HEX.fullmatch(stem) else None


@dataclass
class AssetStore:
    """The asset folder of one server (the module docstring)."""

    root: Path

    def __post_init__(self) -> None:
        for sub in ("blobs", "owners", "tmp"):
            (self.root / sub).mkdir(parents=True, exist_ok=True)
        for stale in (self.root / "tmp").iterdir():  # uploads a previous process left
            stale.unlink(missing_ok=True)

    def install(self) -> None:
        """Make :func:`resolve` find this store (this process and its children)."""
        os.environ[ENV] = str(self.root)

    def _owner_dir(self, who: str | None) -> Path:
        return self.root / "owners" / (who or "_open")

    def blob(self, hex_: str) -> Path | None:
        for ext in KINDS:
            p = self.root / "blobs" / f"{hex_}{ext}"
            if p.is_file():
                return p
        return None

    def owns(self, who: str | None, hex_: str) -> bool:
        return (self._owner_dir(who) / hex_).is_file() and self.blob(hex_) is not None

    def used(self, who: str | None) -> int:
        """Bytes this tenant's assets hold (its quota's count)."""
        d = self._owner_dir(who)
        if not d.is_dir():
            return 0
        total = 0
        for p in d.iterdir():
            try:
                total += int(p.read_text() or 0)
            except (OSError, ValueError):
                continue
        return total

    def temp(self) -> Path:
        return self.root / "tmp" / uuid.uuid4().hex

    def commit(self, who: str | None, hex_: str, tmp: Path, ext: str, size: int) -> bool:
        """Move a verified, checked upload into place and record the tenant's ownership;
        False when the bytes were there already (the temp file is dropped)."""
        created = False
        if self.blob(hex_) is None:
            os.replace(tmp, self.root / "blobs" / f"{hex_}{ext}")
            created = True
        else:
            tmp.unlink(missing_ok=True)
        d = self._owner_dir(who)
        d.mkdir(parents=True, exist_ok=True)
        mark = d / f".{hex_}.{uuid.uuid4().hex}"
        mark.write_text(str(size))
        os.replace(mark, d / hex_)
        return created


def check_access(store: AssetStore | None, body: bytes, who: str | None) -> None:
    """Every ``asset:sha256:<hex>`` a request body names must be one this tenant uploaded:
    404 naming the first that is not (another tenant's asset reads as unknown)."""
    if b"asset:sha256:" not in body:
        return
    from .api.errors import HTTPError

    for m in dict.fromkeys(BODY_NAME.findall(body)):
        hex_ = m.decode()
        if store is None or not store.owns(who, hex_):
            name = PREFIX + hex_
            raise HTTPError(
                404,
                "not_found",
                f"unknown asset {name}: upload it with PUT /v1/assets/{hex_} first",
                errors=[FieldError("file", f"unknown asset {name}")],
            )


def check_file(path: str, ext: str, max_scene_bytes: int | None) -> int:
    """Read an uploaded file the way a render will (every glTF primitive of its default
    scene, or the OBJ/PLY geometry): its triangle count. SceneError names the rule; a
    mesh past the compiled-size budget is a LimitError."""
    from .scene.compile.budget import check_budget, estimate_bytes

    p = Path(path)
    where = "asset"
    if ext == ".glb":
        from .formats import gltf

        g = gltf.read_gltf(p, where, external=False)
        g.name = "the asset"
        ex = gltf.expand(g, {"type": "mesh"}, "asset")
        tris = 0
        for o in ex.objects[0]["children"]:
            _, m, _, pr = o["part"].split("/")
            tris += len(g.primitive(int(m), int(pr)).faces)
    else:
        from .scene import meshio

        # meshio picks the reader by the file's extension: read it under its type's name.
        named = p.with_name(p.name + ext)
        os.link(p, named)
        try:
            tris = len(meshio.load_mesh_file(named, where).faces)
        finally:
            named.unlink(missing_ok=True)
    check_budget(estimate_bytes(1, tris), max_scene_bytes)
    return tris
