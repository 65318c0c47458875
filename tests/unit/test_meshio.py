"""Mesh files and inline meshes (tessera.scene.meshio): OBJ and PLY (ASCII, binary little
and big endian) written here byte by byte with known contents and read back exactly;
polygon fans, per-corner attributes, relative indices; every error names the file and
the line (or the binary element index), or the JSON path of inline data."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from tessera.errors import SceneError
from tessera.scene import meshio
from tessera.scene.meshio import load_mesh_file, mesh_from_arrays

W = "objects[3].file"

QUAD_V = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]]


def _write(tmp_path, name, text: str | bytes):
    p = tmp_path / name
    p.write_bytes(text.encode() if isinstance(text, str) else text)
    return p


def _error(call) -> tuple[str, str]:
    with pytest.raises(SceneError) as ei:
        call()
    errs = ei.value.errors
    assert len(errs) >= 1
    return errs[0].path, errs[0].message


# OBJ -----------------------------------------------------------------------------------


def test_obj_triangles_exact(tmp_path):
    p = _write(
        tmp_path,
        "tri.obj",
        "# two triangles\nv 0 0 0\nv 1.5 0 -2\nv 0.25 1e-3 3\nv -1 -1 -1\nf 1 2 3\nf 1 3 4\n",
    )
    m = load_mesh_file(p, W)
    assert m.name == "tri.obj"
    assert m.vertices.dtype == np.float64 and m.faces.dtype == np.int64
    assert m.vertices.tolist() == [[0, 0, 0], [1.5, 0, -2], [0.25, 1e-3, 3], [-1, -1, -1]]
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3]]
    assert m.normals is None and m.uvs is None


def test_obj_fan_split(tmp_path):
    text = "".join(f"v {x} {y} {z}\n" for x, y, z in QUAD_V) + "v 0.5 2 0\n"
    p = _write(tmp_path, "poly.obj", text + "f 1 2 3 4\nf 4 3 5\nf 1 2 3 5 4\n")
    m = load_mesh_file(p, W)
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3], [3, 2, 4], [0, 1, 2], [0, 2, 4], [0, 4, 3]]


def test_obj_relative_indices(tmp_path):
    p = _write(tmp_path, "rel.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 5 5 5\nf -4 -1 2\n")
    m = load_mesh_file(p, W)
    assert m.faces.tolist() == [[0, 1, 2], [0, 3, 1]]


def test_obj_per_corner_attributes_split_vertices(tmp_path):
    """Vertex 1 carries (u, v) 1 in one face and 5 in the other, and two normals: it must
    become two vertices; every corner keeps the position, (u, v) and normal of the file."""
    text = "".join(f"v {x} {y} {z}\n" for x, y, z in QUAD_V)
    text += "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvt 0.5 0.5\n"
    text += "vn 0 0 1\nvn 0 1 0\n"
    text += "f 1/1/1 2/2/1 3/3/1\nf 1/5/2 3/3/1 4/4/1\n"
    m = load_mesh_file(_write(tmp_path, "attr.obj", text), W)
    vt = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]])
    vn = np.array([[0, 0, 1], [0, 1, 0]])
    corners = [[(1, 1, 1), (2, 2, 1), (3, 3, 1)], [(1, 5, 2), (3, 3, 1), (4, 4, 1)]]
    assert m.uvs is not None and m.normals is not None
    assert len(m.vertices) == 5  # vertex 1 split in two
    for f, face in enumerate(corners):
        for c, (iv, it, iN) in enumerate(face):
            k = m.faces[f, c]
            assert m.vertices[k].tolist() == QUAD_V[iv - 1]
            assert m.uvs[k].tolist() == vt[it - 1].tolist()
            assert m.normals[k].tolist() == vn[iN - 1].tolist()


def test_obj_consistent_attributes_keep_vertices(tmp_path):
    text = "".join(f"v {x} {y} {z}\n" for x, y, z in QUAD_V)
    text += "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3 4/4\n"
    m = load_mesh_file(_write(tmp_path, "uv.obj", text), W)
    assert m.vertices.tolist() == QUAD_V
    assert m.uvs.tolist() == [[0, 0], [1, 0], [1, 1], [0, 1]]
    assert m.normals is None
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3]]


def test_obj_normals_only_and_relative(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf -3//-1 -2//-1 -1//-1\n"
    m = load_mesh_file(_write(tmp_path, "n.obj", text), W)
    assert m.normals.tolist() == [[0, 0, 1]] * 3 and m.uvs is None


def test_obj_tolerates_the_usual_extras(tmp_path):
    """Comments (whole-line and trailing), blank lines, CRLF, tabs, leading spaces,
    o/g/s/usemtl/mtllib/l lines, v with w or colours, vt with one number, mixed corner
    forms across faces."""
    text = (
        "mtllib a.mtl\r\n# header\r\n\r\no thing\r\ng part\r\n"
        "v 0 0 0 1\r\n  v\t1 0 0\r\nv 0 1 0 0.5 0.5 0.5\r\n"
        "vt 0.25\r\nvt 0.5 0.75 0\r\nusemtl red\r\ns off\r\n"
        "f 1 2 3 # trailing comment\r\nf 1/1 2/2 3/2\r\nl 1 2\r\n"
    )
    m = load_mesh_file(_write(tmp_path, "extras.obj", text), W)
    assert len(m.vertices) == 6  # corners with and without (u, v) are split apart
    assert len(m.faces) == 2
    # the face with (u, v): its corners carry them; vt 1 had only u (v = 0)
    f = m.faces[1]
    assert m.uvs[f].tolist() == [[0.25, 0.0], [0.5, 0.75], [0.5, 0.75]]
    assert m.vertices[f].tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    assert m.vertices[m.faces[0]].tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0]]


OBJ_BASE = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"


def test_obj_with_byte_order_mark(tmp_path):
    p = _write(tmp_path, "bom.obj", b"\xef\xbb\xbf" + (OBJ_BASE + "f 1 2 3\n").encode())
    assert load_mesh_file(p, W).faces.tolist() == [[0, 1, 2]]


@pytest.mark.parametrize(
    "body, line, words",
    [
        ("f 1 2 9\n", 5, ["missing vertex", "index 9", "4 vertices"]),
        ("f 1 2 3\nf 0 1 2\n", 6, ["missing vertex", "index 0"]),
        ("f -5 -1 -2\n", 5, ["missing vertex", "-5"]),
        ("f 1 2\n", 5, ["at least 3 vertices", "got 2"]),
        ("f 1 a 3\n", 5, ["'a'", "face corner"]),
        ("f 1/9 2/1 3/1\nvt 0 0\n", 5, ["missing texture", "index 9"]),
        ("vn 0 0 1\nf 1//1 2//2 3//1\n", 6, ["missing normal", "index 2"]),
    ],
)
def test_obj_face_errors_name_file_and_line(tmp_path, body, line, words):
    p = _write(tmp_path, "bad.obj", OBJ_BASE + body)
    path, msg = _error(lambda: load_mesh_file(p, W))
    assert path == W
    assert f"bad.obj line {line}:" in msg, msg
    for w in words:
        assert w in msg, msg


@pytest.mark.parametrize(
    "vline, words",
    [
        ("v nan 0 0", ["not finite"]),
        ("v 0 inf 0", ["not finite"]),
        ("v 0 0 -Infinity", ["not finite"]),
        ("v 0 0", ["vertex needs 3", "got 2"]),
        ("v 0 zero 0", ["'zero' is not a number"]),
    ],
)
def test_obj_vertex_errors_name_the_v_line(tmp_path, vline, words):
    p = _write(tmp_path, "v.obj", "# c\nv 1 2 3\n" + vline + "\nv 0 1 0\nf 1 2 3\n")
    path, msg = _error(lambda: load_mesh_file(p, W))
    assert path == W and "v.obj line 3:" in msg, msg
    for w in words:
        assert w in msg, msg


def test_obj_without_faces_is_empty(tmp_path):
    p = _write(tmp_path, "empty.obj", OBJ_BASE)
    _, msg = _error(lambda: load_mesh_file(p, W))
    assert "empty.obj" in msg and "no faces" in msg


# PLY -----------------------------------------------------------------------------------

TRI_V = [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (1.0, 1.0, 0.0), (0.0, 1.0, 0.5)]


def _ply_header(fmt, nv, nf, vprops, list_types=("uchar", "int"), extra=""):
    h = f"ply\nformat {fmt} 1.0\ncomment written by the test\n{extra}element vertex {nv}\n"
    h += "".join(f"property {t} {n}\n" for t, n in vprops)
    h += f"element face {nf}\nproperty list {list_types[0]} {list_types[1]} vertex_indices\n"
    return h + "end_header\n"


def _ply_binary(order, verts, faces, vprops, list_types=("uchar", "int")):
    codes = {"float": "f", "double": "d", "uchar": "B", "int": "i", "uint": "I", "ushort": "H"}
    fmt = "binary_little_endian" if order == "<" else "binary_big_endian"
    out = _ply_header(fmt, len(verts), len(faces), vprops, list_types).encode()
    vfmt = order + "".join(codes[t] for t, _ in vprops)
    for v in verts:
        out += struct.pack(vfmt, *v)
    for f in faces:
        out += struct.pack(order + codes[list_types[0]], len(f))
        out += struct.pack(order + codes[list_types[1]] * len(f), *f)
    return out


def test_ply_ascii_exact_with_normals_and_uvs(tmp_path):
    vprops = [
        ("float", "x"),
        ("float", "y"),
        ("float", "z"),
        ("float", "nx"),
        ("float", "ny"),
        ("float", "nz"),
        ("float", "s"),
        ("float", "t"),
    ]
    rows = [(*v, 0.0, 0.0, 1.0, v[0], v[1]) for v in TRI_V]
    text = _ply_header("ascii", 4, 2, vprops)
    text += "".join(" ".join(repr(x) for x in r) + "\n" for r in rows)
    text += "3 0 1 2\n4 0 1 2 3\n"
    m = load_mesh_file(_write(tmp_path, "a.ply", text), W)
    assert m.name == "a.ply"
    assert m.vertices.tolist() == [list(v) for v in TRI_V]
    assert m.faces.tolist() == [[0, 1, 2], [0, 1, 2], [0, 2, 3]]
    assert m.normals.tolist() == [[0, 0, 1]] * 4
    assert m.uvs.tolist() == [[v[0], v[1]] for v in TRI_V]


@pytest.mark.parametrize("order", ["<", ">"])
@pytest.mark.parametrize("vtype", ["float", "double"])
@pytest.mark.parametrize(
    "faces, lists",
    [
        ([(0, 1, 2), (0, 2, 3)], ("uchar", "int")),  # triangles only: plyfile's fast path
        ([(0, 1, 2, 3)], ("uchar", "uint")),  # quads only
        ([(0, 1, 2), (0, 1, 2, 3)], ("uchar", "ushort")),  # mixed: the general reader
    ],
)
def test_ply_binary_exact(tmp_path, order, vtype, faces, lists):
    vprops = [(vtype, "x"), (vtype, "y"), (vtype, "z"), ("float", "u"), ("float", "v")]
    rows = [(*v, v[0] * 0.5, 1.0 - v[1]) for v in TRI_V]
    p = _write(tmp_path, "b.ply", _ply_binary(order, rows, faces, vprops, lists))
    m = load_mesh_file(p, W)
    assert m.vertices.tolist() == [list(v) for v in TRI_V]
    want = []
    for f in faces:
        want += [[f[0], f[j], f[j + 1]] for j in range(1, len(f) - 1)]
    assert m.faces.tolist() == want
    assert m.normals is None
    assert m.uvs.tolist() == [[r[3], r[4]] for r in rows]


def test_ply_ascii_errors_name_the_line(tmp_path):
    vp = [("float", "x"), ("float", "y"), ("float", "z")]
    head = _ply_header("ascii", 4, 2, vp)  # 10 header lines: vertices on lines 11-14
    verts = "0 0 0\n1 0 0\n1 1 0\n0 1 0\n"
    cases = [
        (verts + "3 0 1 2\n3 0 1 7\n", 16, "index 7 is out of range"),
        (verts + "3 0 1 2\n2 0 1\n", 16, "at least 3 vertices"),
        (verts.replace("1 1 0", "1 nan 0") + "3 0 1 2\n3 0 2 3\n", 13, "not finite"),
        (verts + "3 0 1 2\n3 0 x 3\n", 16, "cannot read the PLY data"),
        (verts + "3 0 1 2\n", 16, "early end-of-file"),
    ]
    for body, line, words in cases:
        p = _write(tmp_path, "e.ply", head + body)
        path, msg = _error(lambda p=p: load_mesh_file(p, W))
        assert path == W and f"e.ply line {line}:" in msg and words in msg, msg


def test_ply_binary_errors_name_the_element(tmp_path):
    vp = [("float", "x"), ("float", "y"), ("float", "z")]
    good = list(TRI_V)
    p = _write(tmp_path, "e.ply", _ply_binary("<", good, [(0, 1, 2), (0, 1, 9)], vp))
    _, msg = _error(lambda: load_mesh_file(p, W))
    assert "e.ply face 1:" in msg and "index 9 is out of range (the file has 4 vertices)" in msg
    p = _write(tmp_path, "e.ply", _ply_binary(">", good, [(0, 1, 2), (0, 1)], vp))
    _, msg = _error(lambda: load_mesh_file(p, W))
    assert "e.ply face 1:" in msg and "at least 3 vertices" in msg
    bad = [TRI_V[0], TRI_V[1], (np.inf, 0.0, 0.0), TRI_V[3]]
    p = _write(tmp_path, "e.ply", _ply_binary("<", bad, [(0, 1, 2)], vp))
    _, msg = _error(lambda: load_mesh_file(p, W))
    header = len(_ply_header("binary_little_endian", 4, 1, vp))
    assert f"e.ply vertex 2 (byte {header + 2 * 12}):" in msg and "not finite" in msg, msg
    p = _write(tmp_path, "e.ply", _ply_binary("<", good, [(0, 1, 2), (0, 2, 3)], vp)[:-6])
    _, msg = _error(lambda: load_mesh_file(p, W))
    assert "e.ply face 1" in msg and "early end-of-file" in msg, msg


def test_ply_empty_and_unreadable(tmp_path):
    vp = [("float", "x"), ("float", "y"), ("float", "z")]
    p = _write(tmp_path, "none.ply", _ply_binary("<", TRI_V, [], vp))
    _, msg = _error(lambda: load_mesh_file(p, W))
    assert "none.ply" in msg and "no faces" in msg
    p = _write(tmp_path, "hdr.ply", "ply\nformat ascii 1.0\nelement vertex two\nend_header\n")
    _, msg = _error(lambda: load_mesh_file(p, W))
    assert "hdr.ply" in msg and "PLY" in msg
    p = _write(
        tmp_path,
        "noxyz.ply",
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float a\nend_header\n1\n",
    )
    _, msg = _error(lambda: load_mesh_file(p, W))
    assert "noxyz.ply" in msg and "x, y or z" in msg


# Files in general ---------------------------------------------------------------------


def test_unknown_format_and_missing_file(tmp_path):
    p = _write(tmp_path, "mesh.stl", "solid x\nendsolid x\n")
    path, msg = _error(lambda: load_mesh_file(p, W))
    assert path == W and "mesh.stl" in msg and "unknown mesh format '.stl'" in msg
    path, msg = _error(lambda: load_mesh_file(tmp_path / "gone.obj", W))
    assert "cannot read mesh file gone.obj" in msg
    path, msg = _error(lambda: load_mesh_file(tmp_path, W))
    assert "cannot read mesh file" in msg


def test_ply_detected_by_content(tmp_path):
    text = _ply_header("ascii", 3, 1, [("float", "x"), ("float", "y"), ("float", "z")])
    p = _write(tmp_path, "mesh.dat", text + "0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    assert load_mesh_file(p, W).faces.tolist() == [[0, 1, 2]]


def test_size_limit_refuses_before_reading(tmp_path, monkeypatch):
    p = _write(tmp_path, "big.obj", OBJ_BASE + "f 1 2 3\n" * 100)
    _, msg = _error(lambda: load_mesh_file(p, W, max_bytes=100))
    assert "big.obj" in msg and "above the limit" in msg
    monkeypatch.setattr(meshio, "MAX_MESH_FILE_BYTES", 10)
    _, msg = _error(lambda: load_mesh_file(p, W))
    assert "above the limit" in msg
    monkeypatch.setattr(meshio, "_load_obj", lambda *a: pytest.fail("read a refused file"))
    _error(lambda: load_mesh_file(p, W))


def test_obj_and_ply_agree_on_a_bigger_mesh(tmp_path):
    rng = np.random.default_rng(0)
    v = rng.random((300, 3)).astype(np.float32).astype(np.float64)
    f = rng.integers(0, 300, (500, 3))
    obj = "".join(f"v {a!r} {b!r} {c!r}\n" for a, b, c in v.tolist())
    obj += "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f.tolist())
    vp = [("float", "x"), ("float", "y"), ("float", "z")]
    ply = _ply_binary("<", v.tolist(), f.tolist(), vp)
    a = load_mesh_file(_write(tmp_path, "m.obj", obj), W)
    b = load_mesh_file(_write(tmp_path, "m.ply", ply), W)
    assert np.array_equal(a.vertices, v) and np.array_equal(b.vertices, v)
    assert np.array_equal(a.faces, f) and np.array_equal(b.faces, f)


# Inline data ---------------------------------------------------------------------------


def test_inline_lists_and_arrays():
    m = mesh_from_arrays(QUAD_V, [[0, 1, 2, 3]], where="objects[2]")
    assert m.vertices.tolist() == QUAD_V and m.faces.tolist() == [[0, 1, 2], [0, 2, 3]]
    assert m.name == "objects[2]" and m.normals is None and m.uvs is None
    m = mesh_from_arrays(
        np.array(QUAD_V), np.array([[0, 1, 2]]), normals=[[0, 0, 1]] * 4, uvs=np.zeros((4, 2))
    )
    assert m.faces.dtype == np.int64 and m.normals.shape == (4, 3) and m.uvs.shape == (4, 2)
    m = mesh_from_arrays(QUAD_V, [[0, 1, 2], [0, 2, 3, 1]])  # ragged: fans
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3], [0, 3, 1]]


def _inline_errors(**kw):
    args = {"vertices": QUAD_V * 2, "faces": [[0, 1, 2]] * 8, "where": "objects[2]"}
    args.update(kw)
    with pytest.raises(SceneError) as ei:
        mesh_from_arrays(**args)
    return [str(e) for e in ei.value.errors]


def test_inline_errors_name_the_json_path():
    faces = [[0, 1, 2]] * 7 + [[0, 1, 12]]
    assert _inline_errors(faces=faces) == [
        "objects[2].faces[7]: vertex index 12 is out of range (the mesh has 8 vertices)"
    ]
    assert (
        "objects[2].faces[1]: vertex index -1 is out of range"
        in _inline_errors(faces=[[0, 1, 2], [0, -1, 2]])[0]
    )
    assert _inline_errors(faces=[[0, 1, 2], [0, 1]]) == [
        "objects[2].faces[1]: a face needs at least 3 vertices, got 2"
    ]
    assert _inline_errors(faces=[[0, 1, 2], [0, 1.5, 2]])[0].startswith("objects[2].faces[1][1]:")
    assert _inline_errors(faces=[])[0] == "objects[2].faces: the mesh is empty (no faces)"
    verts = [list(v) for v in QUAD_V * 2]
    verts[5] = [1.0, 2.0]
    assert _inline_errors(vertices=verts)[0].startswith("objects[2].vertices[5]: a vertex is 3")
    verts[5] = [1.0, float("nan"), 2.0]
    assert _inline_errors(vertices=verts)[0].startswith("objects[2].vertices[5][1]: not finite")
    verts[5] = [1.0, "a", 2.0]
    assert _inline_errors(vertices=verts)[0].startswith("objects[2].vertices[5][1]: not a number")
    assert _inline_errors(normals=[[0, 0, 1]] * 3)[0].startswith("objects[2].normals: 3 normals")
    assert _inline_errors(uvs=[[0, 0, 0]] * 8)[0].startswith("objects[2].uvs[0]:")


def test_obj_corner_forms_mixed_within_a_file(tmp_path):
    """'1/1/1 2 3/1' has as many slashes as three 'v/vt' corners: must be read per corner."""
    text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0.5 0.5\nvn 0 0 1\n"
    text += "f 1/1/1 2 3/1\nf 2 4 3/1\n"
    m = load_mesh_file(_write(tmp_path, "mixed.obj", text), W)
    assert m.vertices[m.faces].tolist() == [
        [[0, 0, 0], [1, 0, 0], [0, 1, 0]],
        [[1, 0, 0], [1, 1, 0], [0, 1, 0]],
    ]
    assert m.uvs[m.faces[0, 0]].tolist() == [0.5, 0.5] and m.uvs[m.faces[0, 1]].tolist() == [0, 0]
    assert m.normals[m.faces[0, 0]].tolist() == [0, 0, 1]
    assert m.uvs[m.faces[1, 2]].tolist() == [0.5, 0.5]


# Counts and values the file cannot back (issue 27) ----------------------------------------


def _xyz_head(fmt: str, nv: int, nf: int, list_types=("uchar", "int"), x="float x") -> str:
    return (
        f"ply\nformat {fmt} 1.0\nelement vertex {nv}\nproperty {x}\nproperty float y\n"
        f"property float z\nelement face {nf}\n"
        f"property list {list_types[0]} {list_types[1]} vertex_indices\nend_header\n"
    )


@pytest.mark.parametrize("faces", [700_000_000, 900_000_000, 10**10])
def test_ascii_ply_count_bomb_is_refused_before_reading(tmp_path, faces):
    """A 200-byte ASCII PLY whose header claims hundreds of millions of faces: refused
    from its line count, naming the element's header line, before plyfile allocates a
    row for each (which took 71 s and 5.6 GB at 7e8)."""
    text = _xyz_head("ascii", 3, faces) + "0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"
    assert len(text) < 250
    path, msg = _error(lambda: load_mesh_file(_write(tmp_path, "bomb.ply", text), W))
    assert path == W
    assert f"'element face {faces}' (line 7)" in msg and "early end-of-file" in msg, msg
    assert "bomb.ply line 14:" in msg, msg  # where the data ends


@pytest.mark.parametrize("faces", [700_000_000, 10**10])
def test_binary_ply_count_bomb_is_refused_before_reading(tmp_path, faces):
    head = _xyz_head("binary_little_endian", 3, faces).encode()
    body = struct.pack("<9f", 0, 0, 0, 1, 0, 0, 0, 1, 0) + struct.pack("<B3i", 3, 0, 1, 2)
    path, msg = _error(lambda: load_mesh_file(_write(tmp_path, "bomb.ply", head + body), W))
    # a face row is at least its uchar count: the 13 bytes there hold at most 13 rows
    assert "bomb.ply face 13:" in msg and "early end-of-file" in msg, msg
    assert f"needs at least {36 + faces} bytes" in msg and "the file has 49" in msg, msg


def test_binary_vertex_count_past_the_bytes_names_the_byte(tmp_path):
    head = _xyz_head("binary_big_endian", 10**9, 1).encode()
    body = struct.pack(">9f", 0, 0, 0, 1, 0, 0, 0, 1, 0)
    _, msg = _error(lambda: load_mesh_file(_write(tmp_path, "v.ply", head + body), W))
    assert f"v.ply vertex 3 (byte {len(head) + 36}): early end-of-file" in msg, msg


def test_ply_list_length_over_its_type_names_the_line(tmp_path):
    text = _xyz_head("ascii", 3, 1) + "0 0 0\n1 0 0\n0 1 0\n300 0 1 2\n"
    _, msg = _error(lambda: load_mesh_file(_write(tmp_path, "u.ply", text), W))
    assert "u.ply line 13:" in msg and "face 0, property vertex_indices" in msg, msg
    assert "300 is outside the range of uchar (0 to 255)" in msg, msg


@pytest.mark.parametrize(
    ("value", "rule"),
    [
        ("99999999999", "outside the range of int"),
        ("-1", None),  # in range of int: refused as an index below
        ("2.5", "'2.5' is not an integer (int)"),
    ],
)
def test_ply_ascii_index_values_are_checked_by_type(tmp_path, value, rule):
    text = _xyz_head("ascii", 3, 1) + f"0 0 0\n1 0 0\n0 1 0\n3 0 1 {value}\n"
    _, msg = _error(lambda: load_mesh_file(_write(tmp_path, "i.ply", text), W))
    assert "i.ply line 13:" in msg, msg
    assert (rule or "is out of range (the file has 3 vertices)") in msg, msg


def test_ply_list_typed_coordinate_is_refused_from_the_header(tmp_path):
    text = _xyz_head("ascii", 3, 1, x="list uchar float x")
    text += "1 0 0 0\n1 1 0 0\n1 0 1 0\n3 0 1 2\n"
    _, msg = _error(lambda: load_mesh_file(_write(tmp_path, "l.ply", text), W))
    assert "l.ply line 4: vertex property x is a list" in msg, msg


@pytest.mark.parametrize(
    ("lists", "words"), [(("uchar", "float"), "a list of float"), (None, "a single number")]
)
def test_ply_face_indices_must_be_an_integer_list(tmp_path, lists, words):
    text = _xyz_head("ascii", 3, 1, list_types=lists or ("uchar", "int"))
    if lists is None:
        text = text.replace("property list uchar int vertex_indices", "property int vertex_indices")
    text += "0 0 0\n1 0 0\n0 1 0\n" + ("3 0 1 2\n" if lists else "0\n")
    _, msg = _error(lambda: load_mesh_file(_write(tmp_path, "f.ply", text), W))
    assert "f.ply line 8: face vertex_indices is " + words in msg, msg


@pytest.mark.parametrize(
    ("head", "words"),
    [
        ("ply\nformat ascii 1.0\nelement vertex -3\n", "line 3:"),
        ("ply\nformat ascii 1.0\nelement vertex 1e9\n", "line 3:"),
        ("ply\nformat ascii 2.0\n", "line 2:"),
        ("ply\nformat ascii 1.0\nelement vertex 3\nproperty list float int x\n", "line 4:"),
        ("ply\nformat ascii 1.0\nelement vertex 3\nproperty quad x\n", "line 4:"),
        ("ply\nformat ascii 1.0\nproperty float x\n", "line 3:"),
    ],
)
def test_ply_header_rules_name_the_line(tmp_path, head, words):
    p = _write(tmp_path, "h.ply", head + "end_header\n")
    _, msg = _error(lambda: load_mesh_file(p, W))
    assert f"h.ply {words} not a readable PLY header" in msg, msg


def test_ply_header_without_end_is_refused_within_its_bound(tmp_path):
    text = "ply\nformat ascii 1.0\n" + "comment padding\n" * 10_000
    _, msg = _error(lambda: load_mesh_file(_write(tmp_path, "n.ply", text), W))
    assert f"no 'end_header' line in its first {meshio.MAX_PLY_HEADER_BYTES} bytes" in msg


@pytest.mark.parametrize(
    ("face", "what"),
    [
        ("f 1 2 12345678901234567890", "vertex index 12345678901234567890"),
        ("f 1/1 2/12345678901234567890 3/1", "texture index 12345678901234567890"),
        ("f 1/1 2//1 -12345678901234567890/1", "vertex index -12345678901234567890"),
        ("f 1//1 2//1 3//99999999999999999999999", "normal index 99999999999999999999999"),
    ],
)
def test_obj_indices_past_int64_name_the_line_and_the_number(tmp_path, face, what):
    text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\n" + face + "\n"
    _, msg = _error(lambda: load_mesh_file(_write(tmp_path, "big.obj", text), W))
    assert "big.obj line 6:" in msg and what in msg and "out of range" in msg, msg
