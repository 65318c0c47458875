"""Wavefront MTL materials of an OBJ file: the ``mtllib`` files it names (relative to the
OBJ's folder), their ``newmtl`` blocks mapped to Tessera's Phong materials, and which
triangles each ``usemtl`` covers. The OBJ geometry itself is scene/meshio.py's (which
records the line of each face, ``MeshData.face_lines``); the mapping rules are in
docs/scene-format-notes.md ("OBJ materials").

Written here rather than taken from a library: the MTL format is a dozen keywords, and
the readers on PyPI (trimesh's, pywavefront's) neither name the line of a bad value nor
keep a ``map_Kd`` file name that contains spaces.
"""

from __future__ import annotations

import posixpath
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import FieldError, SceneError

MAX_MTL_BYTES = 16 * 2**20  # an MTL file larger than this is refused before it is read
MAX_SHININESS = 1000.0

_OBJ_KEYS = re.compile(rb"^[ \t]*(usemtl|mtllib)(?:[ \t]+([^\r\n#]*))?", re.M)

# map_Kd options and how many arguments each takes (the MTL spec's texture options).
_MAP_OPTIONS = {
    "-blendu": 1,
    "-blendv": 1,
    "-bm": 1,
    "-boost": 1,
    "-cc": 1,
    "-clamp": 1,
    "-imfchan": 1,
    "-mm": 2,
    "-o": 3,
    "-s": 3,
    "-t": 3,
    "-texres": 1,
}


def _fail(where: str, message: str) -> SceneError:
    return SceneError([FieldError(where, message)])


@dataclass
class MtlMaterial:
    name: str
    ka: tuple[float, float, float] | None = None
    kd: tuple[float, float, float] = (0.8, 0.8, 0.8)
    ks: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tf: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ns: float = 0.0
    d: float | None = None
    tr: float | None = None
    ni: float = 1.0
    illum: int = 2
    map_kd: str | None = None  # relative to the scene's file folder (resolved)
    map_line: str = ""  # "box.mtl line 7", for a texture that cannot be read

    def dissolve(self) -> float:
        """Opacity: ``d``; else ``Tr`` read as 1 - d, except Tr 1 (what MeshLab and other
        exporters write for an opaque material) reads as opaque."""
        if self.d is not None:
            return self.d
        if self.tr is not None and self.tr < 1.0:
            return 1.0 - self.tr
        return 1.0

    def to_tessera(self, texture: str | None) -> dict:
        """The Tessera material (docs/scene-format-notes.md, "OBJ materials")."""
        a = min(max(self.dissolve(), 0.0), 1.0)
        kd = np.asarray(self.kd)
        ks = np.asarray(self.ks) if self.illum >= 2 else np.zeros(3)
        out: dict = {
            "diffuse": (kd * a).tolist(),
            "specular": (ks * a).tolist(),
            "shininess": float(min(max(self.ns, 1.0), MAX_SHININESS)),
        }
        if self.ka is not None:
            out["ambient"] = (np.asarray(self.ka) * a).tolist()
        if self.illum in (3, 4, 5, 6, 7, 8, 9):  # reflection on
            out["reflective"] = (ks * a).tolist()
        transparent = (1.0 - a) * np.asarray(self.tf)
        if self.illum in (4, 6, 7, 9) and a == 1.0 and self.d is None and self.tr is None:
            transparent = np.asarray(self.tf)  # glass without a dissolve: its filter colour
        if np.any(transparent > 0):
            out["transparent"] = transparent.tolist()
            out["ior"] = self.ni if self.ni > 0 else 1.0
        if texture is not None:
            out["texture"] = {"image": texture}
        return out


@dataclass
class ObjMaterials:
    """What an OBJ's ``mtllib``/``usemtl`` lines say: the materials read, and per
    ``usemtl`` line (0-based line numbers, ascending) the material name it selects."""

    libraries: list[str]
    materials: dict[str, MtlMaterial]
    use_lines: np.ndarray  # int64 (k,)
    use_names: list[str]
    notes: list[str] = field(default_factory=list)

    def groups(self, face_lines: np.ndarray) -> dict[str | None, np.ndarray]:
        """Triangle indices per material name in force (None: before any ``usemtl``), in
        the order the materials first appear."""
        which = np.searchsorted(self.use_lines, face_lines, side="right") - 1
        names = [None, *self.use_names]
        out: dict[str | None, list[np.ndarray]] = {}
        order = np.argsort(which, kind="stable")
        bounds = np.searchsorted(which[order], np.arange(-1, len(self.use_names) + 1))
        for k in range(len(names)):
            idx = order[bounds[k] : bounds[k + 1]]
            if len(idx):
                out.setdefault(names[k], []).append(idx)
        firsts = {n: min(int(a[0]) for a in v) for n, v in out.items()}
        return {n: np.sort(np.concatenate(out[n])) for n in sorted(out, key=lambda n: firsts[n])}


def scan_obj(path: Path, where: str, base: Path) -> ObjMaterials | None:
    """The ``mtllib``/``usemtl`` lines of an OBJ file (None when it has neither) and the
    materials of the libraries it names (a library that is not there is noted and
    skipped; its materials then render with Tessera's default)."""
    try:
        data = path.read_bytes()
    except OSError as e:
        raise _fail(where, f"cannot read mesh file {path.name}: {e.strerror or e}") from None
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    hits = list(_OBJ_KEYS.finditer(data))
    if not hits:
        return None
    nl = np.flatnonzero(np.frombuffer(data, dtype=np.uint8) == 10)
    libs: list[str] = []
    use_lines: list[int] = []
    use_names: list[str] = []
    for h in hits:
        arg = (h.group(2) or b"").decode("utf-8", "replace").strip()
        line = int(np.searchsorted(nl, h.start()))
        if h.group(1) == b"usemtl":
            use_lines.append(line)
            use_names.append(arg)
        elif arg:
            libs.extend(_library_names(path.parent, arg))
    mats: dict[str, MtlMaterial] = {}
    notes: list[str] = []
    for lib in libs:
        p = _inside(path.parent, lib, base)
        if p is None:
            raise _fail(where, f"{path.name}: mtllib {lib!r} resolves outside the allowed folder")
        if not p.is_file():
            notes.append(f"{path.name}: mtllib {lib!r} not found (its materials are the default)")
            continue
        for m in read_mtl(p, where, base).values():
            mats.setdefault(m.name, m)
    for n in dict.fromkeys(use_names):
        if n not in mats:
            notes.append(f"{path.name}: usemtl {n!r} names no material read (the default used)")
    return ObjMaterials(libs, mats, np.asarray(use_lines, dtype=np.int64), use_names, notes)


def _library_names(folder: Path, arg: str) -> list[str]:
    """``mtllib`` arguments: the whole rest of the line when it names a file (a name with
    spaces), else its space-separated names."""
    if (folder / arg).is_file():
        return [arg]
    return arg.split()


def _inside(folder: Path, rel: str, base: Path) -> Path | None:
    """``folder / rel`` resolved, or None when it lies outside ``base``."""
    rel = rel.replace("\\", "/")
    if rel.startswith("/") or "\0" in rel:
        return None
    try:
        root = base.resolve()
        p = (folder / rel).resolve()
    except (OSError, ValueError):
        return None
    return p if root in p.parents else None


def _floats(vals: list[str], n: int, where: str, at: str) -> tuple[float, ...]:
    try:
        got = tuple(float(v) for v in vals)
    except ValueError:
        raise _fail(where, f"{at}: expected numbers, got {' '.join(vals)!r}") from None
    if len(got) == 1 and n == 3:
        got = got * 3  # "Kd 0.5" is grey
    if len(got) != n or not all(np.isfinite(got)) or any(v < 0 for v in got):
        raise _fail(where, f"{at}: expected {n} finite numbers >= 0, got {' '.join(vals)!r}")
    return got


def read_mtl(path: Path, where: str, base: Path) -> dict[str, MtlMaterial]:
    """The materials of one MTL file; each problem names the file and line."""
    try:
        size = path.stat().st_size
        if size > MAX_MTL_BYTES:
            raise _fail(where, f"{path.name} is larger than {MAX_MTL_BYTES} bytes")
        text = path.read_bytes().decode("utf-8", "replace")
    except OSError as e:
        raise _fail(where, f"cannot read {path.name}: {e.strerror or e}") from None
    out: dict[str, MtlMaterial] = {}
    cur: MtlMaterial | None = None
    for no, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        key, _, rest = line.replace("\t", " ").partition(" ")
        rest = rest.strip()
        at = f"{path.name} line {no}"
        vals = rest.split()
        if key == "newmtl":
            cur = MtlMaterial(rest)
            out.setdefault(rest, cur)
            continue
        if cur is None:
            if key.lower() in ("ka", "kd", "ks", "ns", "d", "tr", "ni", "illum", "map_kd"):
                raise _fail(where, f"{at}: {key} before any newmtl")
            continue
        k = key.lower()
        if k in ("ka", "kd", "ks", "tf"):
            if vals and vals[0] in ("spectral", "xyz"):
                raise _fail(where, f"{at}: {key} {vals[0]} colours are not read (only r g b)")
            setattr(cur, k, _floats(vals, 3, where, at))
        elif k in ("ns", "ni", "d", "tr"):
            if vals and vals[0] == "-halo":
                vals = vals[1:]
            (v,) = _floats(vals[:1], 1, where, at) if vals else (None,)
            if v is None:
                raise _fail(where, f"{at}: {key} needs a number")
            setattr(cur, k, v)
        elif k == "illum":
            try:
                cur.illum = int(vals[0])
            except (IndexError, ValueError):
                raise _fail(where, f"{at}: illum needs an integer 0-10") from None
            if not 0 <= cur.illum <= 10:
                raise _fail(where, f"{at}: illum {cur.illum} is not 0-10")
        elif k == "map_kd":
            name = _map_file(rest)
            if not name:
                raise _fail(where, f"{at}: map_Kd names no file")
            p = _inside(path.parent, name, base)
            if p is None:
                raise _fail(where, f"{at}: map_Kd {name!r} resolves outside the allowed folder")
            cur.map_kd = posixpath.relpath(p.as_posix(), base.resolve().as_posix())
            cur.map_line = at
        # Other keywords (Ke, map_Ks, bump, refl, ...) are not part of Tessera's material.
    return out


def _map_file(rest: str) -> str:
    """The file name of a ``map_Kd`` line: what follows its options (it may hold spaces)."""
    toks = list(re.finditer(r"\S+", rest))
    i = 0
    while i < len(toks) and toks[i].group().lower() in _MAP_OPTIONS:
        most = _MAP_OPTIONS[toks[i].group().lower()]
        i += 1
        for _ in range(most):  # -o/-s/-t take 1 to 3 numbers, the others one word
            if i >= len(toks) or (most > 1 and not _is_number(toks[i].group())):
                break
            i += 1
    return rest[toks[i].start() :].strip() if i < len(toks) else ""


def _is_number(t: str) -> bool:
    try:
        float(t)
    except ValueError:
        return False
    return True


def part_faces(groups: dict[str | None, np.ndarray], part: str, where: str) -> np.ndarray:
    """The triangle indices of part ``material/NAME`` (``material/`` for the faces before
    any ``usemtl``)."""
    if not part.startswith("material/"):
        raise _fail(where, f"{part!r} is not 'material/NAME' (an OBJ part)")
    name = part[len("material/") :] or None
    if name not in groups:
        raise _fail(where, f"the OBJ has no faces under usemtl {name!r}")
    return groups[name]
