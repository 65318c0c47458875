"""Triangle meshes from files (Wavefront OBJ, PLY ASCII and binary) and from inline scene
data, as plain arrays: ``MeshData`` (float64 vertices, int64 triangles, optional per-vertex
normals and (u, v)). Every problem is a ``SceneError`` whose message names the file and
the line (OBJ and ASCII PLY) or the element index (binary PLY), or the JSON path of
inline data, and the rule that was broken.

Library choice (measured on this machine, a UV sphere of 1,000,000 triangles and 501,501
vertices; import time after NumPy):

  ===================  ===========  =================================================
  reader               import       load
  ===================  ===========  =================================================
  plyfile 1.1          0.4-4 ms     binary PLY 22-29 ms (fixed-length face lists,
                                    memory-mapped); 2.4 s when polygon sizes vary
  trimesh 5.2          79 ms        binary PLY 23 ms; OBJ 1.3 s
  ===================  ===========  =================================================

PLY is read with **plyfile** (imported lazily): it costs nothing to import and reads
binary triangle meshes at memory speed. The only hand-written part is choosing its fast
path: faces are first read as fixed-length lists of 3 (then 4), and plyfile's own check of
the list lengths sends anything else to its general reader.

OBJ is parsed here, with NumPy over the whole text, because no well-kept reader gives
what the product needs: trimesh (the obvious candidate, 79 ms to import, a cost every
render process would pay) merges a vertex used with different ``vt`` in different faces
into one (the second (u, v) is lost), reads index 0 as the last vertex, silently drops
faces of fewer than three vertices and accepts ``v`` lines of two numbers, and reports no
line numbers; meshio, pywavefront and tinyobjloader on PyPI do not split per-corner
attributes either or are unmaintained. The parser classifies lines by their first bytes,
parses all numbers of a kind in one ``np.fromstring`` call, resolves negative (relative)
indices against the count defined before each face, splits vertices whose corners carry
different ``vt``/``vn`` (only then), and fans polygons. Only an error takes the slow path
(a line-by-line scan) to find and name the offending line.
"""

from __future__ import annotations

import functools
import logging
import os
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FieldError, LimitError, SceneError

log = logging.getLogger("tessera.scene")

MAX_MESH_FILE_BYTES = 512 * 2**20  # 512 MiB: larger files are refused before reading

_UV_NAMES = [("u", "v"), ("s", "t"), ("texture_u", "texture_v"), ("texture_s", "texture_t")]
_FACE_LIST_NAMES = ("vertex_indices", "vertex_index")


@dataclass
class MeshData:
    """A triangle mesh. ``faces`` index ``vertices`` (zero-based); ``normals`` and ``uvs``,
    where the source has them, are per vertex (corners with different attributes in an OBJ
    have been split into separate vertices). ``name``: the file's name, or the JSON path of
    inline data."""

    vertices: np.ndarray  # (n, 3) float64
    faces: np.ndarray  # (m, 3) int64
    normals: np.ndarray | None  # (n, 3) float64
    uvs: np.ndarray | None  # (n, 2) float64
    name: str
    face_lines: np.ndarray | None = None  # OBJ: (m,) int32, the 0-based line of each face


def _fail(where: str, message: str) -> SceneError:
    return SceneError([FieldError(where, message)])


def _reader(fmt: str):
    """A file reader ``(path, where) -> MeshData`` whose own failures (an exception that
    is not the product's error: a case its checks missed) are still a SceneError naming
    the file, and logged with their traceback as the bug they are."""

    def wrap(read):
        @functools.wraps(read)
        def guarded(p: Path, where: str) -> MeshData:
            try:
                return read(p, where)
            except (SceneError, LimitError):
                raise
            except MemoryError:
                raise LimitError(
                    [
                        FieldError(
                            where, f"{p.name}: reading the mesh needs more memory than allowed"
                        )
                    ]
                ) from None
            except Exception as e:  # noqa: BLE001 - never a 500 for a file's content
                log.warning("the %s reader failed on %s", fmt, p.name, exc_info=True)
                raise _fail(
                    where, f"{p.name}: not a readable {fmt} file ({type(e).__name__})"
                ) from None

        return guarded

    return wrap


def _fan(corners: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Triangles (t, 3) of polygons given as flat corner values and corner counts (each >= 3),
    split into fans (a, b, c), (a, c, d), ..."""
    if len(counts) and np.all(counts == 3):
        return corners.reshape(-1, 3)
    start = np.cumsum(counts) - counts
    ntri = counts - 2
    tri_face = np.repeat(np.arange(len(counts)), ntri)
    j = np.arange(len(tri_face)) - np.repeat(np.cumsum(ntri) - ntri, ntri)  # 0.. within face
    s = start[tri_face]
    return np.stack([corners[s], corners[s + j + 1], corners[s + j + 2]], axis=1)


# ---------------------------------------------------------------------------------------
# Files


def load_mesh_file(
    path: str | os.PathLike, where: str, *, max_bytes: int | None = None
) -> MeshData:
    """Read an OBJ or PLY file (by extension, or by content for PLY). ``where`` is the JSON
    path the errors are filed under (e.g. ``objects[3].file``). Files above ``max_bytes``
    (default ``MAX_MESH_FILE_BYTES``) are refused before they are read."""
    p = Path(path)
    limit = MAX_MESH_FILE_BYTES if max_bytes is None else max_bytes
    try:
        size = p.stat().st_size
    except OSError as e:
        raise _fail(where, f"cannot read mesh file {p.name}: {e.strerror or e}") from None
    if not p.is_file():
        raise _fail(where, f"cannot read mesh file {p.name}: not a file")
    if size > limit:
        raise _fail(
            where,
            f"mesh file {p.name} is {size / 2**20:.1f} MiB, above the limit of "
            f"{limit / 2**20:.1f} MiB",
        )
    try:
        with open(p, "rb") as f:
            head = f.read(4)
    except OSError as e:
        raise _fail(where, f"cannot read mesh file {p.name}: {e.strerror or e}") from None
    ext = p.suffix.lower()
    if head[:3] == b"ply" or ext == ".ply":
        return _load_ply(p, where)
    if ext == ".obj":
        return _load_obj(p, where)
    raise _fail(
        where, f"{p.name}: unknown mesh format {ext or '(no extension)'!r} (expected .obj or .ply)"
    )


# OBJ -----------------------------------------------------------------------------------

_WS = np.zeros(256, dtype=bool)
_WS[[9, 10, 11, 12, 13, 32]] = True
_WS_SPLIT = re.compile(rb"[\t\n\v\f\r ]+")


def _parse_numbers(blob: bytes, dtype) -> np.ndarray | None:
    """All whitespace-separated numbers of ``blob``, or None if any token is not one."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            return np.fromstring(blob, dtype=dtype, sep=" ")
        except (ValueError, DeprecationWarning):
            return None


class _Lines:
    """The lines of an OBJ text as offsets into one byte buffer."""

    def __init__(self, data: bytes):
        buf = np.frombuffer(data + b"\n", dtype=np.uint8)
        nl = np.flatnonzero(buf == 10)
        hashes = np.flatnonzero(buf == 35)
        if len(hashes):  # comments: blank from '#' to the end of its line
            buf = buf.copy()
            line = np.searchsorted(nl, hashes)
            _, first = np.unique(line, return_index=True)
            mark = np.zeros(len(buf) + 1, dtype=np.int8)
            mark[hashes[first]] += 1
            mark[nl[line[first]]] -= 1
            buf[np.cumsum(mark[:-1], dtype=np.int8).view(bool)] = 32
        self.data = buf[:-1].tobytes() if len(hashes) else data
        self.buf = buf
        self.start = np.concatenate([[0], nl[:-1] + 1])
        self.end = nl  # exclusive, at the '\n'
        n = len(self.start)
        pad = np.concatenate([buf, np.zeros(3, dtype=np.uint8)])
        self.c0, self.c1, self.c2 = (pad[self.start + i] for i in range(3))
        self.c1 = np.where(self.end - self.start > 1, self.c1, 10)
        self.c2 = np.where(self.end - self.start > 2, self.c2, 10)
        self.n = n

    def kind(self, key: bytes) -> np.ndarray:
        """Indices of the lines that start with keyword ``key`` followed by whitespace."""
        if len(key) == 1:
            m = (self.c0 == key[0]) & _WS[self.c1]
        else:
            m = (self.c0 == key[0]) & (self.c1 == key[1]) & _WS[self.c2]
        return np.flatnonzero(m)

    def blob(self, idx: np.ndarray, skip: int) -> tuple[np.ndarray, np.ndarray]:
        """The bytes of lines ``idx`` (ascending), each ending in a newline, concatenated,
        their first ``skip`` bytes (the keyword) blanked; with each line's offset in it.
        Lines of one kind come in long runs, copied a run at a time."""
        s = self.start[idx]
        brk = np.flatnonzero(idx[1:] != idx[:-1] + 1) + 1
        r0 = np.concatenate([[0], brk])
        r1 = np.concatenate([brk, [len(idx)]])
        a, b = s[r0], self.end[idx[r1 - 1]] + 1  # keep the newline
        lens = b - a
        at = np.cumsum(lens) - lens
        out = np.concatenate([self.buf[x:y] for x, y in zip(a.tolist(), b.tolist(), strict=True)])
        run = np.repeat(np.arange(len(r0)), r1 - r0)
        offs = s - a[run] + at[run]
        for j in range(skip):
            out[offs + j] = 32
        return out, offs

    def text(self, i: int) -> str:
        return self.data[self.start[i] : self.end[i]].decode("utf-8", "replace").strip()

    def tokens(self, i: int) -> list[str]:
        """The whitespace-separated tokens of line ``i``, split at the bytes the fast path
        counts as whitespace (``str.split`` would also split at \\x1c-\\x1f and Unicode
        spaces, and disagree with it about the number of corners)."""
        raw = self.data[self.start[i] : self.end[i]]
        return [t.decode("utf-8", "replace") for t in _WS_SPLIT.split(raw) if t]


def _token_counts(blob: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Whitespace-separated tokens per line of ``blob`` (lines start at ``offsets``)."""
    if not len(offsets):
        return np.zeros(0, dtype=np.int64)
    ws = _WS[blob]
    tok = ~ws
    tok[1:] &= ws[:-1]
    return np.add.reduceat(tok.view(np.uint8), offsets, dtype=np.int64)


def _slashes_per_token(blob: np.ndarray) -> np.ndarray:
    """The number of '/' in each whitespace-separated token of ``blob``."""
    ws = _WS[blob]
    tok = ~ws
    tok[1:] &= ws[:-1]
    starts = np.flatnonzero(tok)
    at = np.searchsorted(starts, np.flatnonzero(blob == 47), side="right") - 1
    return np.bincount(at, minlength=len(starts))


def _obj_numbers(
    lines: _Lines,
    idx: np.ndarray,
    skip: int,
    want: tuple[int, int],
    take: int,
    name: str,
    where: str,
    what: str,
) -> np.ndarray:
    """(len(idx), take) float64 from lines ``idx`` that carry want[0]..want[1] numbers."""
    if not len(idx):
        return np.zeros((0, take))
    blob, offs = lines.blob(idx, skip)
    counts = _token_counts(blob, offs)
    vals = _parse_numbers(blob.tobytes(), np.float64)
    bad_count = (counts < want[0]) | (counts > want[1])
    if vals is None or bad_count.any():
        for li in idx:  # slow path: find the first bad line
            toks = lines.tokens(li)[1:]
            if not want[0] <= len(toks) <= want[1]:
                raise _fail(
                    where,
                    f"{name} line {li + 1}: {what} needs {want[0]}"
                    + (f" to {want[1]}" if want[1] != want[0] else "")
                    + f" numbers, got {len(toks)}: {lines.text(li)!r}",
                )
            for t in toks:
                try:
                    float(t)
                except ValueError:
                    raise _fail(
                        where, f"{name} line {li + 1}: {t!r} is not a number: {lines.text(li)!r}"
                    ) from None
        raise _fail(where, f"{name}: malformed {what} lines")  # pragma: no cover
    if np.all(counts == take):
        out = vals.reshape(-1, take)
    else:  # extra components (v x y z w, vt u v w) dropped, missing optional ones zero
        start = np.cumsum(counts) - counts
        out = np.zeros((len(idx), take))
        for c in range(take):
            has = counts > c
            out[has, c] = vals[start[has] + c]
    bad = ~np.isfinite(out).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise _fail(
            where,
            f"{name} line {idx[i] + 1}: {what} coordinate is not finite "
            f"(NaN or infinity): {lines.text(idx[i])!r}",
        )
    return out


@_reader("OBJ")
def _load_obj(p: Path, where: str) -> MeshData:
    name = p.name
    try:
        data = p.read_bytes()
    except OSError as e:
        raise _fail(where, f"cannot read mesh file {name}: {e.strerror or e}") from None
    if data.startswith(b"\xef\xbb\xbf"):  # a UTF-8 byte-order mark
        data = data[3:]
    lines = _Lines(data)
    # A keyword may follow leading whitespace: re-read with every line stripped (rare).
    lead = np.flatnonzero(_WS[lines.c0] & (lines.c0 != 10))
    if len(lead):
        content = np.add.reduceat((~_WS[lines.buf]).view(np.uint8), lines.start, dtype=np.int64)
        if np.any(content[lead] > 0):
            lines = _Lines(b"\n".join(ln.strip() for ln in lines.data.split(b"\n")))
    vi, ti, ni, fi = lines.kind(b"v"), lines.kind(b"vt"), lines.kind(b"vn"), lines.kind(b"f")
    v = _obj_numbers(lines, vi, 1, (3, 7), 3, name, where, "vertex")  # x y z [w | r g b [a]]
    vt = _obj_numbers(lines, ti, 2, (1, 3), 2, name, where, "texture")  # u [v [w]]
    vn = _obj_numbers(lines, ni, 2, (3, 3), 3, name, where, "normal")
    if not len(fi):
        raise _fail(where, f"{name}: the mesh is empty (no faces)")

    blob, offs = lines.blob(fi, 1)
    counts = _token_counts(blob, offs)
    short = np.flatnonzero(counts < 3)
    if len(short):
        li = fi[short[0]]
        raise _fail(
            where,
            f"{name} line {li + 1}: a face needs at least 3 vertices, got "
            f"{counts[short[0]]}: {lines.text(li)!r}",
        )
    ncorner = int(counts.sum())
    raw = blob.tobytes()
    slashes = raw.count(b"/")
    doubles = raw.count(b"//")
    fields = None
    if slashes and np.any(_slashes_per_token(blob) != slashes // ncorner):
        slashes = -1  # corners of different forms: the line-by-line reader
    if slashes == 0:
        fields, has_t, has_n = 1, False, False
    elif slashes == 2 * ncorner and doubles == ncorner:
        fields, has_t, has_n = 2, False, True
        raw = raw.replace(b"//", b" ")
    elif slashes == 2 * ncorner and doubles == 0:
        fields, has_t, has_n = 3, True, True
        raw = raw.replace(b"/", b" ")
    elif slashes == ncorner and doubles == 0:
        fields, has_t, has_n = 2, True, False
        raw = raw.replace(b"/", b" ")
    vals = _parse_numbers(raw, np.int64) if fields else None
    if vals is not None and len(vals) and max(vals.max(), -vals.min()) >= _MAX_INDEX:
        vals = None  # NumPy saturates what int64 cannot hold: the slow path names it
    if vals is None or len(vals) != ncorner * fields:
        cv, ct, cn = _obj_corners_slow(lines, fi, name, where, (len(v), len(vt), len(vn)))
        has_t, has_n = bool((ct != 0).any()), bool((cn != 0).any())
    else:
        vals = vals.reshape(ncorner, fields)
        zero = np.zeros(ncorner, dtype=np.int64)
        cv = vals[:, 0]
        ct = vals[:, 1] if has_t else zero
        cn = vals[:, -1] if has_n else zero
    face_of = np.repeat(np.arange(len(fi)), counts)
    line_of_corner = fi[face_of]
    cv = _resolve(cv, line_of_corner, vi, len(v), name, where, lines, "vertex", True)
    ct = _resolve(ct, line_of_corner, ti, len(vt), name, where, lines, "texture", False)
    cn = _resolve(cn, line_of_corner, ni, len(vn), name, where, lines, "normal", False)

    normals = uvs = None
    if has_t or has_n:
        tt = ct if has_t else np.full(ncorner, -1)
        nn = cn if has_n else np.full(ncorner, -1)
        # Does every corner of a vertex carry the same (vt, vn)? Then no split is needed.
        key_t = np.full(len(v), -2, dtype=np.int64)
        key_n = np.full(len(v), -2, dtype=np.int64)
        key_t[cv], key_n[cv] = tt, nn
        if np.all(key_t[cv] == tt) and np.all(key_n[cv] == nn):
            verts = v
            if has_t:
                uvs = np.zeros((len(v), 2))
                m = key_t >= 0
                uvs[m] = vt[key_t[m]]
            if has_n:
                normals = np.zeros((len(v), 3))
                m = key_n >= 0
                normals[m] = vn[key_n[m]]
        else:  # split: one vertex per distinct (v, vt, vn)
            nt1, nn1 = len(vt) + 1, len(vn) + 1
            if (len(v) + 1) * nt1 * nn1 < 2**62:  # one int64 key per corner: a fast unique
                key = (cv * nt1 + (tt + 1)) * nn1 + (nn + 1)
                ukey, inv = np.unique(key, return_inverse=True)
                uniq = np.stack([ukey // (nt1 * nn1), ukey // nn1 % nt1 - 1, ukey % nn1 - 1], 1)
            else:
                keys = np.stack([cv, tt, nn], axis=1)
                uniq, inv = np.unique(keys, axis=0, return_inverse=True)
            inv = inv.reshape(-1)
            verts = v[uniq[:, 0]]
            if has_t:
                uvs = (
                    np.where((uniq[:, 1] >= 0)[:, None], vt[np.maximum(uniq[:, 1], 0)], 0.0)
                    if len(vt)
                    else np.zeros((len(uniq), 2))
                )
            if has_n:
                normals = (
                    np.where((uniq[:, 2] >= 0)[:, None], vn[np.maximum(uniq[:, 2], 0)], 0.0)
                    if len(vn)
                    else np.zeros((len(uniq), 3))
                )
            cv = inv
    else:
        verts = v
    faces = _fan(cv, counts)
    face_lines = np.repeat(fi, counts - 2).astype(np.int32)  # usemtl ranges (formats/mtl.py)
    return MeshData(verts, faces.astype(np.int64), normals, uvs, name, face_lines)


def _resolve(c, line_of_corner, def_lines, total, name, where, lines, what, required):
    """OBJ indices (1-based, or negative: relative to those defined before the face) to
    zero-based; 0 marks an absent index (-1 out) where the attribute is optional."""
    before = np.searchsorted(def_lines, line_of_corner)  # defined above each face line
    out = np.where(c < 0, before + c, c - 1)
    absent = c == 0
    if required:
        bad = absent | (out < 0) | (out >= total)
    else:
        bad = ~absent & ((out < 0) | (out >= total))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        li = line_of_corner[k]
        if c[k] == 0 and required:
            rule = f"{what} index 0 (OBJ indices start at 1)"
        elif c[k] < 0:
            rule = (
                f"relative {what} index {c[k]} reaches before the first {what} "
                f"({before[k]} defined above this line)"
            )
        else:
            many = {"vertex": "vertices", "texture": "texture coordinates"}.get(what, what + "s")
            rule = f"{what} index {c[k]} is out of range (the file has {total} {many})"
        raise _fail(
            where,
            f"{name} line {li + 1}: face refers to a missing {what}: {rule}: {lines.text(li)!r}",
        )
    return np.where(absent, -1, out) if not required else out


_MAX_INDEX = 2**62  # no file has this many lines: an index this large is out of range


def _obj_corners_slow(
    lines: _Lines, fi: np.ndarray, name: str, where: str, totals: tuple[int, int, int]
):
    """Corner indices (v, vt, vn; 0 where absent) of face lines of mixed or odd forms,
    line by line, naming the first malformed line (``totals``: vertices, texture
    coordinates and normals the file has, for an index past any of them)."""
    cv, ct, cn = [], [], []
    for li in fi:
        for tok in lines.tokens(li)[1:]:
            parts = tok.split("/")
            try:
                if len(parts) > 3 or not parts[0]:
                    raise ValueError
                a = int(parts[0])
                b = int(parts[1]) if len(parts) > 1 and parts[1] else 0
                c = int(parts[2]) if len(parts) > 2 and parts[2] else 0
            except ValueError:
                raise _fail(
                    where,
                    f"{name} line {li + 1}: {tok!r} is not a face corner "
                    f"(v, v/vt, v//vn or v/vt/vn): {lines.text(li)!r}",
                ) from None
            for x, what, total, many in zip(
                (a, b, c),
                ("vertex", "texture", "normal"),
                totals,
                ("vertices", "texture coordinates", "normals"),
                strict=True,
            ):
                if abs(x) >= _MAX_INDEX:
                    raise _fail(
                        where,
                        f"{name} line {li + 1}: face refers to a missing {what}: {what} "
                        f"index {x} is out of range (the file has {total} {many}): "
                        f"{lines.text(li)!r}",
                    )
            cv.append(a)
            ct.append(b)
            cn.append(c)
    return (
        np.array(cv, dtype=np.int64),
        np.array(ct, dtype=np.int64),
        np.array(cn, dtype=np.int64),
    )


# PLY -----------------------------------------------------------------------------------
#
# The header is read here first (plyfile turns its counts into allocations before it reads
# a row: ``np.empty(count)`` of an ASCII element), and every count is bounded by the bytes
# the file has: a binary row takes at least its fixed fields and its list lengths; an ASCII
# row is a line of its own (plyfile reads one row per line) with at least one character and
# one separator per property. Only then does plyfile read the data; any exception of its own or of NumPy's is
# turned into an error naming the file, the element and the line (ASCII) or the row and
# byte offset (binary).

MAX_PLY_HEADER_BYTES = 64 * 1024
"""A PLY header is a few short lines; one without ``end_header`` in this many bytes is refused."""

# PLY type names (both spellings) -> (NumPy kind, bytes)
_PLY_TYPES = {
    "char": ("i", 1),
    "int8": ("i", 1),
    "uchar": ("u", 1),
    "uint8": ("u", 1),
    "short": ("i", 2),
    "int16": ("i", 2),
    "ushort": ("u", 2),
    "uint16": ("u", 2),
    "int": ("i", 4),
    "int32": ("i", 4),
    "uint": ("u", 4),
    "uint32": ("u", 4),
    "float": ("f", 4),
    "float32": ("f", 4),
    "double": ("f", 8),
    "float64": ("f", 8),
}
_PLY_FORMATS = ("ascii", "binary_little_endian", "binary_big_endian")


@dataclass(frozen=True)
class _PlyProperty:
    name: str
    type: str  # the value's PLY type name
    count_type: str | None  # a list's length type; None for a scalar
    line: int  # header line


@dataclass(frozen=True)
class _PlyElement:
    name: str
    count: int
    props: tuple[_PlyProperty, ...]
    line: int

    def min_row_bytes(self) -> int:
        """Fewest bytes of one binary row (its lists empty)."""
        n = 0
        for pr in self.props:
            n += _PLY_TYPES[pr.type if pr.count_type is None else pr.count_type][1]
        return n

    def min_row_tokens(self) -> int:
        """Fewest numbers on one ASCII row (its lists empty)."""
        return len(self.props)

    def row_bytes(self) -> int | None:
        """Bytes of every binary row, when no list makes them vary."""
        if any(pr.count_type is not None for pr in self.props):
            return None
        return self.min_row_bytes()


@dataclass(frozen=True)
class _PlyLayout:
    ascii: bool
    elements: tuple[_PlyElement, ...]
    header_lines: int
    header_bytes: int

    def element(self, name: str) -> _PlyElement | None:
        return next((el for el in self.elements if el.name == name), None)

    def where(self, file: str, element: str, row: int) -> str:
        """'FILE line L' (ASCII: one row per line after the header) or 'FILE ELEMENT ROW',
        with its byte offset where the rows before it have a fixed size."""
        before_rows = before_bytes = 0
        fixed = True
        for el in self.elements:
            if el.name == element:
                break
            before_rows += el.count
            size = el.row_bytes()
            fixed = fixed and size is not None
            before_bytes += el.count * (size or 0)
        else:
            fixed = False
        if self.ascii:
            return f"{file} line {self.header_lines + before_rows + row + 1}"
        el = self.element(element)
        size = el.row_bytes() if el is not None else None
        if fixed and size is not None:
            return f"{file} {element} {row} (byte {self.header_bytes + before_bytes + row * size})"
        return f"{file} {element} {row}"


def _ply_layout(p: Path, where: str) -> _PlyLayout:
    """The header's elements and properties, by the grammar plyfile reads: 'ply', then
    lines ending like the first one, up to 'end_header'."""
    name = p.name
    try:
        with open(p, "rb") as f:
            head = f.read(MAX_PLY_HEADER_BYTES)
    except OSError as e:
        raise _fail(where, f"cannot read mesh file {name}: {e.strerror or e}") from None
    nl = next((x for x in (b"\r\n", b"\n", b"\r") if head.startswith(b"ply" + x)), None)
    if nl is None:
        raise _fail(where, f"{name} line 1: not a PLY file (it starts with 'ply' on a line)")
    end = head.find(nl + b"end_header" + nl)
    if end < 0:
        raise _fail(
            where,
            f"{name}: not a readable PLY header: no 'end_header' line in its first "
            f"{min(len(head), MAX_PLY_HEADER_BYTES)} bytes",
        )
    header_bytes = end + 2 * len(nl) + len(b"end_header")
    try:
        lines = head[:end].decode("ascii").split(nl.decode())
    except UnicodeDecodeError as e:
        n = head[: e.start].count(nl) + 1
        raise _fail(where, f"{name} line {n}: the PLY header is not ASCII text") from None

    def bad(n: int, rule: str) -> SceneError:
        return _fail(where, f"{name} line {n}: not a readable PLY header: {rule}")

    fmt, elements = None, []  # elements: [name, count, [props], line]
    for n, line in enumerate(lines[1:], 2):
        w = line.split()
        if not w or w[0] in ("comment", "obj_info"):
            continue
        if w[0] == "format":
            if fmt is not None or elements or len(w) != 3 or w[1] not in _PLY_FORMATS:
                raise bad(n, f"expected one 'format {{{'|'.join(_PLY_FORMATS)}}} 1.0' first")
            if w[2] != "1.0":
                raise bad(n, f"version {w[2]!r} (expected 1.0)")
            fmt = w[1]
        elif fmt is None:
            raise bad(n, "the 'format' line must come first")
        elif w[0] == "element":
            if len(w) != 3:
                raise bad(n, "expected 'element NAME COUNT'")
            if not w[2].isdigit() or not w[2].isascii():
                raise bad(n, f"element count {w[2]!r} is not a whole number >= 0")
            elements.append([w[1], int(w[2]), [], n])
        elif w[0] == "property":
            if not elements:
                raise bad(n, "a property before any element")
            if len(w) == 5 and w[1] == "list":
                ct, vt, pname = w[2], w[3], w[4]
                if ct not in _PLY_TYPES or _PLY_TYPES[ct][0] == "f":
                    raise bad(n, f"list length type {ct!r} is not an integer type")
            elif len(w) == 3 and w[1] != "list":
                ct, vt, pname = None, w[1], w[2]
            else:
                raise bad(n, "expected 'property TYPE NAME' or 'property list TYPE TYPE NAME'")
            if vt not in _PLY_TYPES:
                raise bad(n, f"unknown type {vt!r} (one of {', '.join(_PLY_TYPES)})")
            if any(pr.name == pname for pr in elements[-1][2]):
                raise bad(n, f"property {pname!r} is declared twice")
            elements[-1][2].append(_PlyProperty(pname, vt, ct, n))
        else:
            raise bad(n, f"unknown keyword {w[0]!r}")
    if fmt is None:
        raise bad(len(lines), "no 'format' line")
    if len({e[0] for e in elements}) != len(elements):
        raise bad(len(lines), "an element is declared twice")
    return _PlyLayout(
        fmt == "ascii",
        tuple(_PlyElement(e[0], e[1], tuple(e[2]), e[3]) for e in elements),
        len(lines) + 1,
        header_bytes,
    )


def _count_lines(p: Path, start: int) -> int:
    """An upper bound on the lines after byte ``start`` as a text reader with universal
    newlines splits them ('\\n', '\\r' and '\\r\\n' each end one)."""
    n, last = 0, b"\n"
    with open(p, "rb") as f:
        f.seek(start)
        while chunk := f.read(1 << 22):
            n += chunk.count(b"\n") + chunk.count(b"\r")
            last = chunk[-1:]
    return n + (last not in (b"\n", b"\r"))


def _check_ply_counts(p: Path, layout: _PlyLayout, where: str) -> None:
    """Refuse a header whose counts the file's bytes cannot hold, before anything is
    allocated for them: ASCII rows against its lines and bytes, binary rows against their
    fewest bytes."""
    name = p.name
    have = p.stat().st_size - layout.header_bytes
    lines = _count_lines(p, layout.header_bytes) if layout.ascii else 0
    rows = need = 0
    for el in layout.elements:
        decl = f"'element {el.name} {el.count}' (line {el.line})"
        if layout.ascii:
            if rows + el.count > lines:
                raise _fail(
                    where,
                    f"{layout.where(name, el.name, lines - rows)}: early end-of-file: "
                    f"{decl} needs {rows + el.count} lines of data in all, the file has "
                    f"{lines} after its header",
                )
            need += el.count * max(1, 2 * el.min_row_tokens())
        else:
            need += el.count * el.min_row_bytes()
        if need - layout.ascii > have:  # ASCII: the last line may lack its newline
            row = el.count
            if not layout.ascii and el.min_row_bytes():
                row = el.count - -(-(need - have) // el.min_row_bytes())
            at = layout.where(name, el.name, max(0, row)) if not layout.ascii else name
            raise _fail(
                where,
                f"{at}: early end-of-file: {decl} needs at least {need} bytes of data in "
                f"all, the file has {have} after its header",
            )
        rows += el.count


def _check_ply_properties(p: Path, layout: _PlyLayout, where: str) -> tuple[str, list[str]]:
    """The face list's name and the vertex properties to read, checked to be of the
    kinds the mesh takes (coordinates are numbers, not lists; vertex indices a list of
    integers)."""
    name = p.name
    vert = layout.element("vertex")
    if vert is None:
        raise _fail(where, f"{name}: no 'vertex' element")
    props = {pr.name: pr for pr in vert.props}
    if not {"x", "y", "z"} <= set(props):
        raise _fail(where, f"{name}: the vertex element lacks x, y or z")
    used = ["x", "y", "z", "nx", "ny", "nz", *(c for uv in _UV_NAMES for c in uv)]
    for c in used:
        pr = props.get(c)
        if pr is not None and pr.count_type is not None:
            raise _fail(
                where,
                f"{name} line {pr.line}: vertex property {c} is a list; a coordinate is "
                "one number (property TYPE NAME)",
            )
    face = layout.element("face")
    if face is None or face.count == 0:
        raise _fail(where, f"{name}: the mesh is empty (no faces)")
    fprops = {pr.name: pr for pr in face.props}
    fprop = next((n for n in _FACE_LIST_NAMES if n in fprops), None)
    if fprop is None:
        raise _fail(where, f"{name}: the face element has no vertex_indices list")
    pr = fprops[fprop]
    if pr.count_type is None or _PLY_TYPES[pr.type][0] == "f":
        got = "a single number" if pr.count_type is None else f"a list of {pr.type}"
        raise _fail(
            where,
            f"{name} line {pr.line}: face {fprop} is {got}; vertex indices are a list of "
            "integers (property list uchar int vertex_indices)",
        )
    return fprop, [c for c in used if c in props]


def _ply_token_rule(tok: str, type_: str) -> str | None:
    """Why ``tok`` is not a value of PLY type ``type_`` (None when it is one)."""
    kind, size = _PLY_TYPES[type_]
    if kind == "f":
        try:
            float(tok)
        except ValueError:
            return f"{tok!r} is not a number"
        return None
    try:
        v = int(tok)
    except ValueError:
        return f"{tok!r} is not an integer ({type_})"
    lo, hi = (
        (0, 2 ** (8 * size) - 1)
        if kind == "u"
        else (-(2 ** (8 * size - 1)), 2 ** (8 * size - 1) - 1)
    )
    if not lo <= v <= hi:
        return f"{tok} is outside the range of {type_} ({lo} to {hi})"
    return None


def _ply_ascii_fault(p: Path, layout: _PlyLayout) -> str | None:
    """The first malformed row of an ASCII PLY, read line by line as plyfile reads it:
    'FILE line L: cannot read the PLY data (ELEMENT ROW, property P): RULE' (None if
    every row reads)."""
    import io

    with open(p, "rb") as raw:
        raw.seek(layout.header_bytes)
        f = io.TextIOWrapper(raw, "ascii", errors="replace")
        for el in layout.elements:
            for k in range(el.count):
                line = f.readline()
                at = f"{layout.where(p.name, el.name, k)}: cannot read the PLY data ({el.name} {k}"
                if not line:
                    return f"{at}): early end-of-file ({el.count} rows declared)"
                toks = iter(line.split())
                for pr in el.props:
                    what = f"{at}, property {pr.name})"
                    t = next(toks, None)
                    if t is None:
                        return f"{what}: early end-of-line"
                    if pr.count_type is not None:
                        rule = _ply_token_rule(t, pr.count_type)
                        if rule is not None:
                            return f"{what}: list length {rule}"
                        for _ in range(int(t)):
                            v = next(toks, None)
                            if v is None:
                                return f"{what}: early end-of-line (the list has {t} values)"
                            if (rule := _ply_token_rule(v, pr.type)) is not None:
                                return f"{what}: {rule}"
                    elif (rule := _ply_token_rule(t, pr.type)) is not None:
                        return f"{what}: {rule}"
                if next(toks, None) is not None:
                    return f"{at}): more numbers than its properties"
    return None


def _read_ply(p: Path, layout: _PlyLayout, where: str):
    """plyfile's PlyData of the file, every failure a SceneError naming where."""
    import plyfile  # lazily: only PLY scenes pay for it (it is cheap anyway)

    # Binary: fixed-length face lists first (3, then 4): plyfile memory-maps those and
    # checks every row's length; any mismatch falls through to its general reader, whose
    # error counts. ASCII has one reader.
    err: BaseException | None = None
    for k in (None,) if layout.ascii else (3, 4, None):
        try:
            kl = {"face": {n: k for n in _FACE_LIST_NAMES}} if k else {}
            return plyfile.PlyData.read(str(p), known_list_len=kl)
        except plyfile.PlyElementParseError as e:
            err = e
            if k:
                continue
        except MemoryError:
            raise
        except Exception as e:  # noqa: BLE001 - plyfile's and NumPy's own (Overflow, Value...)
            err = e
        break
    fault = _ply_ascii_fault(p, layout) if layout.ascii else None
    if fault is not None:
        raise _fail(where, fault)
    raise _fail(where, _ply_error_message(p, layout, err))


@_reader("PLY")
def _load_ply(p: Path, where: str) -> MeshData:
    name = p.name
    layout = _ply_layout(p, where)
    _check_ply_counts(p, layout, where)
    fprop, vprops = _check_ply_properties(p, layout, where)
    data = _read_ply(p, layout, where)

    def locate(element: str, row: int) -> str:
        return layout.where(name, element, row)

    vert = data["vertex"]
    col = {c: np.asarray(vert[c], dtype=np.float64) for c in vprops}
    v = np.stack([col[c] for c in "xyz"], axis=1)
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise _fail(
            where,
            f"{locate('vertex', i)}: vertex coordinate is not finite "
            f"(NaN or infinity): {v[i].tolist()}",
        )
    normals = None
    if {"nx", "ny", "nz"} <= col.keys():
        normals = np.stack([col[c] for c in ("nx", "ny", "nz")], 1)
    uvs = None
    for a, b in _UV_NAMES:
        if {a, b} <= col.keys():
            uvs = np.stack([col[a], col[b]], axis=1)
            break
    raw = data["face"][fprop]
    if raw.dtype != object:  # fixed-length lists: (m, k)
        arr = np.asarray(raw, dtype=np.int64).reshape(len(raw), -1)
        counts = np.full(len(arr), arr.shape[1], dtype=np.int64)
        corners = arr.ravel()
    else:
        counts = np.fromiter((len(f) for f in raw), dtype=np.int64, count=len(raw))
        corners = (
            np.concatenate([np.asarray(f, dtype=np.int64).ravel() for f in raw])
            if len(raw)
            else np.zeros(0, np.int64)
        )
    short = np.flatnonzero(counts < 3)
    if len(short):
        i = int(short[0])
        raise _fail(
            where, f"{locate('face', i)}: a face needs at least 3 vertices, got {counts[i]}"
        )
    badc = (corners < 0) | (corners >= len(v))
    if badc.any():
        k = int(np.flatnonzero(badc)[0])
        i = int(np.searchsorted(np.cumsum(counts), k, side="right"))
        raise _fail(
            where,
            f"{locate('face', i)}: face refers to a missing vertex: vertex "
            f"index {corners[k]} is out of range (the file has {len(v)} vertices)",
        )
    return MeshData(v, _fan(corners, counts).astype(np.int64), normals, uvs, name)


def _ply_error_message(p: Path, layout: _PlyLayout, err: BaseException | None) -> str:
    import plyfile

    name = p.name
    if isinstance(err, plyfile.PlyElementParseError):
        el = err.element.name if err.element is not None else "?"
        where_ = layout.where(name, el, err.row if err.row is not None else 0)
        prop = f" (property {err.prop.name})" if err.prop is not None else ""
        return f"{where_}: cannot read the PLY data{prop}: {err.message}"
    if isinstance(err, plyfile.PlyHeaderParseError):
        line = f" line {err.line}" if err.line else ""
        return f"{name}{line}: not a readable PLY header: {err.message}"
    if isinstance(err, OSError):
        return f"cannot read mesh file {name}: {err.strerror or err}"
    if isinstance(err, UnicodeDecodeError):
        return f"{name}: the PLY data is not ASCII text"
    return f"{name}: not a readable PLY file ({type(err).__name__})"


# ---------------------------------------------------------------------------------------
# Inline data


def mesh_from_arrays(
    vertices, faces, normals=None, uvs=None, where: str = "objects[0]"
) -> MeshData:
    """Validate inline mesh data (nested lists or arrays): vertices [[x, y, z], ...] finite,
    faces [[i, j, k, ...], ...] zero-based with at least 3 vertices each (fanned),
    normals/uvs one per vertex. Errors name the JSON path below ``where``."""
    errs: list[FieldError] = []
    v = _rows(vertices, 3, f"{where}.vertices", "vertex", errs)
    n = len(v) if v is not None else 0
    nrm = _rows(normals, 3, f"{where}.normals", "normal", errs) if normals is not None else None
    uv = _rows(uvs, 2, f"{where}.uvs", "texture coordinate", errs) if uvs is not None else None
    for arr, key in ((nrm, "normals"), (uv, "uvs")):
        if arr is not None and v is not None and len(arr) != n:
            errs.append(
                FieldError(f"{where}.{key}", f"{len(arr)} {key} for {n} vertices (one per vertex)")
            )
    tri = _faces(faces, n if v is not None else None, f"{where}.faces", errs)
    if errs:
        raise SceneError(errs[:20])
    return MeshData(v, tri, nrm, uv, where)


def _rows(data, k: int, path: str, what: str, errs: list[FieldError]) -> np.ndarray | None:
    try:
        a = np.asarray(data, dtype=np.float64)
        if a.ndim == 2 and a.shape[1] == k and np.isfinite(a).all() and _no_bools(data):
            return a
    except (ValueError, TypeError):
        pass
    if not isinstance(data, (list, tuple, np.ndarray)):
        errs.append(FieldError(path, f"expected a list of {what} rows, got {type(data).__name__}"))
        return None
    before = len(errs)
    out = np.zeros((len(data), k))
    for i, row in enumerate(data):
        if not isinstance(row, (list, tuple, np.ndarray)) or len(row) != k:
            got = len(row) if isinstance(row, (list, tuple, np.ndarray)) else type(row).__name__
            errs.append(FieldError(f"{path}[{i}]", f"a {what} is {k} numbers, got {got}"))
        else:
            for j, x in enumerate(row):
                if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)):
                    errs.append(FieldError(f"{path}[{i}][{j}]", f"not a number: {x!r}"))
                elif not np.isfinite(x):
                    errs.append(FieldError(f"{path}[{i}][{j}]", f"not finite: {x!r}"))
                else:
                    out[i, j] = x
        if len(errs) - before >= 10:
            break
    return None if len(errs) > before else out


def _no_bools(data) -> bool:
    if isinstance(data, np.ndarray):
        return data.dtype != bool
    first = data[0] if len(data) else None
    return not (isinstance(first, (list, tuple)) and first and isinstance(first[0], bool))


def _faces(data, n: int | None, path: str, errs: list[FieldError]) -> np.ndarray:
    if data is None or (hasattr(data, "__len__") and len(data) == 0):
        errs.append(FieldError(path, "the mesh is empty (no faces)"))
        return np.zeros((0, 3), dtype=np.int64)
    a = None
    try:
        a = np.asarray(data)
    except (ValueError, TypeError):
        a = None
    if a is not None and a.ndim == 2 and a.shape[1] >= 3 and a.dtype.kind in "iu":
        counts = np.full(len(a), a.shape[1], dtype=np.int64)
        corners = a.astype(np.int64).ravel()
    else:  # ragged, or something to word an error about
        if not isinstance(data, (list, tuple, np.ndarray)):
            errs.append(FieldError(path, f"expected a list of faces, got {type(data).__name__}"))
            return np.zeros((0, 3), dtype=np.int64)
        before = len(errs)
        cl, cc = [], []
        for i, f in enumerate(data):
            if not isinstance(f, (list, tuple, np.ndarray)):
                errs.append(
                    FieldError(
                        f"{path}[{i}]",
                        f"a face is a list of vertex indices, got {type(f).__name__}",
                    )
                )
            elif len(f) < 3:
                errs.append(
                    FieldError(f"{path}[{i}]", f"a face needs at least 3 vertices, got {len(f)}")
                )
            else:
                ok = True
                for j, x in enumerate(f):
                    if isinstance(x, bool) or not (
                        isinstance(x, (int, np.integer))
                        or (isinstance(x, (float, np.floating)) and float(x).is_integer())
                    ):
                        errs.append(
                            FieldError(
                                f"{path}[{i}][{j}]", f"a vertex index is an integer, got {x!r}"
                            )
                        )
                        ok = False
                if ok:
                    cl.extend(int(x) for x in f)
                    cc.append(len(f))
            if len(errs) - before >= 10:
                return np.zeros((0, 3), dtype=np.int64)
        if len(errs) > before:
            return np.zeros((0, 3), dtype=np.int64)
        counts = np.array(cc, dtype=np.int64)
        corners = np.array(cl, dtype=np.int64)
    if n is not None:
        bad = (corners < 0) | (corners >= n)
        if bad.any():
            ends = np.cumsum(counts)
            for k in np.flatnonzero(bad)[:10]:
                i = int(np.searchsorted(ends, k, side="right"))
                errs.append(
                    FieldError(
                        f"{path}[{i}]",
                        f"vertex index {corners[k]} is out of range (the mesh has {n} vertices)",
                    )
                )
            return np.zeros((0, 3), dtype=np.int64)
    return _fan(corners, counts).astype(np.int64)
