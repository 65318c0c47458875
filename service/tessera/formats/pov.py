"""Export a Tessera scene as POV-Ray 3.7 scene description language (SDL).

``tessera export --pov SCENE.json -o OUT.pov`` writes the scene so that

    povray +IOUT.pov +Oout.png +FN +W<width> +H<height> -A +WT2 -D -V -P File_Gamma=1.0

renders the same image as Tessera (linear radiance clamped to 8 bits), up to the
approximations listed below.  The mapping follows ``shared/peers/bench_scene.pov``,
checked there to agree with an independent float64 renderer to 1/255:

* **Camera.**  POV's ``angle`` is the *horizontal* field of view:
  ``2 atan(tan(fov_y / 2) * aspect)``; ``up y`` and ``right -x*aspect`` make the
  image right-handed (the spec's ``u = w x up`` points to the right of the image)
  and ``sky`` carries the scene's ``up`` vector.
* **Shapes.**  sphere, box, cylinder (``open`` when uncapped), cone (apex radius 0,
  ``open`` when uncapped) and plane in object space; each primitive's composed
  object-to-world transform (groups flattened, float64) is written as one ``matrix``
  (POV multiplies row vectors, so the 3x4 is written transposed).  The primitives are
  read through ``tessera.scene.flat.flatten`` (the one flattening: the same order,
  matrices and materials as the compiler and the reference; bulk-path scenes, whose
  ``objects`` list is empty, included).
* **Meshes.**  Each distinct mesh source is ``#declare``d once as a ``mesh2`` (one more
  declaration only where the same mesh is also used with another ``smooth`` or ``closed``
  setting): ``vertex_vectors``, ``normal_vectors`` when ``smooth`` and the mesh has vertex
  normals (POV interpolates them barycentrically, as the spec), ``uv_vectors`` when the
  mesh has (u, v) and a material using it has a texture, ``face_indices`` (POV reuses
  them for the normals and uvs), and ``inside_vector`` for ``closed`` meshes (which also
  get the ``interior``, as closed shapes do); each object is ``object { NAME ... matrix
  <...> }``.  POV stores mesh vertices in single precision (about 1e-7 relative).  Mesh
  data come from ``meshes=`` or are loaded with ``tessera.scene.meshes.load_meshes``.
* **Finish.**  ``pigment = kd * O_d``, ``diffuse 1``, ``brilliance 1``;
  ``ambient = ka * I_a * O_a / (kd * O_d)`` per channel with ``ambient_light 1``;
  ``phong = ks * O_s``, ``phong_size = n``; ``reflection { rgb O_r }`` (no Fresnel,
  no metallic); ``max_trace_level = max_depth + 1`` and ``adc_bailout 0``.
* **Refraction.**  ``transmit = O_t`` with the pigment divided by ``1 - O_t`` (POV
  scales ambient and diffuse by the opacity), ``interior { ior }`` for closed
  shapes (sphere, box, capped cylinder/cone); open shapes and planes get no
  interior, so rays pass unbent as the spec's thin sheets.  No Fresnel.
* **Opaque shadows.**  POV lets light through transparent objects; the spec's
  shadows are opaque.  A transparent object is written ``no_shadow`` together with
  an invisible opaque twin (``no_image no_reflection``) that only shadow rays see.
  ``image.shadows: false`` writes every object ``no_shadow``.
* **Lights.**  POV's fade is ``2 / (1 + (d / fade_distance)^fade_power)``.  The
  spec's ``f_att = min(1, 1 / (c1 + c2 d + c3 d^2))`` maps exactly when
  ``c1 >= 1`` and at most one of ``c2, c3`` is non-zero: colour ``I / (2 c1)``,
  ``fade_power 1`` with ``fade_distance c1 / c2``, or ``fade_power 2`` with
  ``fade_distance sqrt(c1 / c3)``; ``c2 = c3 = 0`` is an unattenuated light of
  colour ``I / c1``.  Directional lights are ``parallel`` lights placed far
  outside the scene.  Spot lights are ``spotlight`` with ``radius = angle -
  penumbra``, ``falloff = angle``, ``tightness 0``.

Approximations (each written as a comment into the exported file where it applies):

* attenuation with both ``c2`` and ``c3`` non-zero, or ``c1 < 1`` (where the spec's
  ``min(1, ...)`` clamp is active near the light): a ``fade_power 2`` light fitted
  to match ``f_att`` at the distance from the light to the camera's ``look_at``;
* colour-dependent ``specular`` (POV's phong amount is a scalar: the channel mean
  is used) and colour-dependent ``transparent`` (POV's ``transmit`` is a scalar:
  the channel mean is used);
* ``ambient`` where ``kd * O_d`` is 0 in a channel (POV multiplies ambient by the
  pigment): that channel's ambient is lost;
* ``O_t = 1`` with a non-zero diffuse colour (fully transmitting yet coloured);
* total internal reflection in a closed object with ``O_t < 1`` and ``ior != 1``: POV
  weights the internally reflected ray by 1, the spec by ``O_t`` (a glass box with
  ``O_t = 0.85``: 8.5 % of the pixels off by up to 34/255; with the weight 1 in the
  reference, none);
* transparent thin sheets (planes, open cylinders/cones, open meshes): POV passes a ray
  through a surface without an ``interior`` without spending a trace level, the spec
  spends one depth per crossing, so the images differ where a ray tree reaches
  ``max_depth`` through sheets (three clear planes at ``max_depth`` 2: every pixel);
* spot penumbra: POV blends in cos(angle) with a smoothstep, the spec in angle;
* ``clamp_bounces: true`` (POV never clamps intermediate radiance);
* textures (the untextured diffuse colour is exported; a mesh without (u, v) ignores
  its texture in the spec too, so that is no approximation);
* ``image.samples`` / ``adaptive``: render POV with ``-A`` (one ray per pixel
  centre) or its own antialiasing; the sample grids differ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..abi import OBJ_CAPPED, OBJ_SMOOTH
from ..lights import BY_NAME as LIGHT_KINDS
from ..materials import of as material_model
from ..scene import model as M
from ..scene.animation import still
from ..scene.flat import FlatScene, flatten
from ..scene.meshes import meshes_for
from ..scene.model import Scene
from ..shapes import get as get_shape

__all__ = ["PovExport", "export_pov", "povray_command", "write_pov"]


def _num(x: float) -> str:
    """A float in POV syntax with enough digits to round-trip float64."""
    x = float(x)
    if x == 0.0:
        return "0"
    if x == int(x) and abs(x) < 1e15:
        return str(int(x))
    return repr(x)


def _vec(v) -> str:
    return "<" + ", ".join(_num(c) for c in v) + ">"


def _rgb(v) -> str:
    return "rgb " + _vec(v)


def _show(v) -> str:
    """A colour or vector for a message: (0.72, 0.45, 0.27), not NumPy reprs."""
    return "(" + ", ".join(f"{float(c):.6g}" for c in v) + ")"


@dataclass
class PovExport:
    """The exported SDL text and the approximations it had to make."""

    text: str
    approximations: list[str] = field(default_factory=list)
    width: int = 0
    height: int = 0


@dataclass
class _Flat:
    """One primitive of ``flatten(scene)``: object-space shape, object->world matrix,
    resolved material, JSON path, and for a mesh its loaded data and flags."""

    shape: M.Primitive
    matrix: np.ndarray
    material: M.MaterialBase
    path: str
    mesh: int = -1  # index into the scene's distinct meshes
    data: object = None  # MeshData of a mesh
    smooth: bool = False
    closed: bool = False


def _primitives(flat: FlatScene, meshes: list) -> list[_Flat]:
    out = []
    for i, shape, m, mat in flat.items():
        k = int(flat.mesh[i])
        f = _Flat(shape, m, mat, flat.path(i))
        if k >= 0:
            flags = int(flat.flags[i])
            f.mesh, f.data = k, meshes[k]
            f.closed = bool(flags & OBJ_CAPPED)
            f.smooth = bool(flags & OBJ_SMOOTH) and getattr(meshes[k], "normals", None) is not None
        out.append(f)
    return out


def _mesh_numbers(a: np.ndarray) -> list[str]:
    """``<a, b, ...>`` per row of a float array, each number as :func:`_num` writes it
    (plain decimal that round-trips float64; never a NumPy repr)."""
    rows = np.asarray(a, dtype=np.float64).tolist()
    return ["<" + ", ".join(_num(x) for x in row) + ">" for row in rows]


def _mesh_name(k: int, smooth: bool, closed: bool) -> str:
    return f"Tessera_mesh_{k}" + ("_smooth" if smooth else "") + ("_closed" if closed else "")


def _mesh2(name: str, data, smooth: bool, closed: bool, uv: bool, where: str) -> str:
    """``#declare NAME = mesh2 { ... }`` of one mesh variant."""
    v = np.asarray(data.vertices, dtype=np.float64)
    f = np.asarray(data.faces, dtype=np.int64)
    label = getattr(data, "name", "") or where
    out = [
        f"// mesh {label}: {len(v)} vertices, {len(f)} triangles\n",
        f"#declare {name} = mesh2 {{\n",
    ]

    def block(key: str, items: list[str]) -> None:
        out.append(f"  {key} {{ {len(items)},\n    " + ",\n    ".join(items) + "\n  }\n")

    block("vertex_vectors", _mesh_numbers(v))
    if smooth:
        block("normal_vectors", _mesh_numbers(data.normals))
    if uv:
        block("uv_vectors", _mesh_numbers(data.uvs))
    block("face_indices", [f"<{a}, {b}, {c}>" for a, b, c in f.tolist()])
    if closed:
        # Any direction not in a face's plane; POV counts crossings along it for inside.
        out.append("  inside_vector <0.2672612419124244, 0.5345224838248488, 0.8017837257372732>\n")
    out.append("}\n\n")
    return "".join(out)


def _matrix(m: np.ndarray) -> str:
    """POV ``matrix`` of a column-vector affine 4x4 (POV multiplies row vectors)."""
    cols = [m[0:3, j] for j in range(4)]  # row j of POV's matrix = column j of ours
    return "matrix <" + ", ".join(_num(c) for col in cols for c in col) + ">"


def _closed(shape: M.Primitive) -> bool:
    """The shape encloses a volume (its registry entry, tessera/shapes/<type>.py)."""
    return bool(get_shape(shape.type).closed(shape.__dict__))


def _geometry(shape: M.Primitive) -> tuple[str, str]:
    """(POV keyword, its body) of an analytic shape in object space (its ``pov``)."""
    return get_shape(shape.type).pov(shape, _num, _vec)


@dataclass
class _MaterialContext:
    """What a material model's ``pov`` hook is given: the scene, the notes it adds to (and
    the JSON path they name), whether the texture applies, and the formatters."""

    scene: Scene
    notes: list[str]
    where: str
    textured: bool
    num = staticmethod(_num)
    rgb = staticmethod(_rgb)
    show = staticmethod(_show)


def _texture(
    scene: Scene, mat: M.MaterialBase, notes: list[str], where: str, textured: bool = True
) -> str:
    """``pigment``/``finish`` (and ``interior`` handled by the caller) of a material, its
    model's (tessera/materials/<model>.py: pov); ``textured`` False where the spec itself
    ignores the texture (a mesh without uvs)."""
    return material_model(mat).pov(mat, _MaterialContext(scene, notes, where, textured))


def _fade(
    c: tuple[float, float, float], color: np.ndarray, d_ref: float, notes: list[str], where: str
) -> str:
    """Colour and fade of a point/spot light with spec attenuation ``c``."""
    c1, c2, c3 = (float(x) for x in c)
    exact = c1 >= 1.0 and (c2 == 0.0 or c3 == 0.0)
    if exact and c2 == 0.0 and c3 == 0.0:
        return f"color {_rgb(color / c1)}"
    if exact and c3 == 0.0:
        return f"color {_rgb(color / (2 * c1))} fade_distance {_num(c1 / c2)} fade_power 1"
    if exact:
        return (
            f"color {_rgb(color / (2 * c1))} fade_distance {_num(math.sqrt(c1 / c3))} fade_power 2"
        )
    # Fit POV's 2 (I / 2) / (1 + (d / D)^2) to f_att at d_ref: D = d_ref / sqrt(1/f - 1).
    den = c1 + c2 * d_ref + c3 * d_ref * d_ref
    f_ref = 1.0 if den <= 0 else min(1.0, 1.0 / den)
    notes.append(
        f"{where}: attenuation {_show(c)} has no exact POV fade: fitted fade_power 2 at d = {d_ref:.6g}"
    )
    if den <= 0:
        return f"color {_rgb(color)}"
    if f_ref >= 1.0:
        return f"color {_rgb(color)}"
    D = d_ref / math.sqrt(1.0 / f_ref - 1.0)
    return f"color {_rgb(color / 2)} fade_distance {_num(D)} fade_power 2"


@dataclass
class _LightContext:
    """What a light kind's ``pov`` hook is given: the number, vector and colour formatters,
    the scene's bounding sphere, and the light's notes and POV fade."""

    centre: np.ndarray
    radius: float
    look_at: np.ndarray
    notes: list[str]
    where: str
    num = staticmethod(_num)
    vec = staticmethod(_vec)
    rgb = staticmethod(_rgb)

    def note(self, text: str) -> None:
        self.notes.append(f"{self.where}: {text}")

    def fade(self, light) -> str:
        """Colour and fade of a light at a place, its attenuation fitted at the distance
        from it to the camera's look_at point."""
        d_ref = float(np.linalg.norm(self.look_at - np.asarray(light.position, dtype=np.float64)))
        return _fade(
            light.attenuation,
            np.asarray(light.color, dtype=np.float64),
            d_ref,
            self.notes,
            self.where,
        )


def _scene_radius(scene: Scene, flat: list[_Flat]) -> tuple[np.ndarray, float]:
    """Centre and radius of a sphere holding the camera, the lights and bounded objects."""
    pts = [
        np.asarray(scene.camera.eye, dtype=np.float64),
        np.asarray(scene.camera.look_at, dtype=np.float64),
    ]
    for lt in scene.lights:
        if getattr(lt, "position", None) is not None:  # a light at a place (not directional)
            pts.append(np.asarray(lt.position, dtype=np.float64))
    bounds = [_bound(f) for f in flat]
    for f, b in zip(flat, bounds, strict=True):
        pts.append(f.matrix[:3, 3].copy())
        if b is not None:
            pts.append(f.matrix[:3, :3] @ b[0] + f.matrix[:3, 3])
    p = np.array(pts)
    lo, hi = p.min(axis=0), p.max(axis=0)
    centre = 0.5 * (lo + hi)
    radius = float(np.linalg.norm(hi - lo)) + 1.0
    for f, b in zip(flat, bounds, strict=True):
        if b is not None:
            radius += 2.0 * _extent(f, b)
    return centre, radius


def _mesh_bound(data) -> tuple[np.ndarray, float]:
    v = np.asarray(data.vertices, dtype=np.float64)
    c = 0.5 * (v.min(axis=0) + v.max(axis=0))
    return c, float(np.sqrt(((v - c) ** 2).sum(axis=1).max()))


def _bound(f: _Flat) -> tuple[np.ndarray, float] | None:
    """Object-space bounding sphere of a primitive (None: unbounded), its shape's own
    (``bounding_sphere`` in tessera/shapes/<type>.py; a mesh's from its vertices)."""
    if f.mesh >= 0:
        return _mesh_bound(f.data)
    return get_shape(f.shape.type).bounding_sphere(f.shape.__dict__)


def _extent(f: _Flat, bound: tuple[np.ndarray, float]) -> float:
    return bound[1] * float(np.linalg.norm(f.matrix[:3, :3], 2))


def export_pov(
    scene: Scene,
    *,
    width: int | None = None,
    height: int | None = None,
    source: str = "",
    meshes: list | None = None,
    scene_dir: str | None = None,
) -> PovExport:
    """The POV-Ray 3.7 SDL of ``scene`` (``width``/``height`` override the image size used
    for the camera's aspect ratio). ``meshes``: loaded MeshData, one per
    ``flatten(scene).meshes`` entry; when None they are loaded by
    ``tessera.scene.meshes.load_meshes`` (files relative to ``scene_dir``)."""
    scene = still(scene)  # an animated scene exports as its first frame
    notes: list[str] = []
    img = scene.image
    w = int(width or img.width)
    h = int(height or img.height)
    aspect = w / h
    cam = scene.camera
    fs = flatten(scene)
    flat = _primitives(fs, meshes_for(fs, meshes, scene_dir=scene_dir))
    out: list[str] = []
    out.append(f"// Exported by tessera export --pov{(' from ' + source) if source else ''}.\n")
    out.append(
        f"// Render: povray +I<this file> +Oout.png +FN +W{w} +H{h} -A +WT2 -D -V -P "
        "File_Gamma=1.0\n"
    )
    out.append("#version 3.7;\n\n")
    out.append("global_settings {\n  assumed_gamma 1.0\n")
    out.append(
        f"  max_trace_level {img.max_depth + 1}\n  adc_bailout 0\n  ambient_light rgb 1\n}}\n\n"
    )
    out.append(f"background {{ {_rgb(img.background)} }}\n\n")
    if img.clamp_bounces:
        notes.append("image.clamp_bounces: POV does not clamp intermediate radiance")
    if img.samples > 1 or img.adaptive is not None:
        notes.append("image.samples/adaptive: use POV's own antialiasing (+A...); grids differ")

    hfov = math.degrees(2.0 * math.atan(math.tan(math.radians(cam.fov_y) / 2.0) * aspect))
    out.append(
        "camera {\n  perspective\n"
        f"  location {_vec(cam.eye)}\n"
        f"  sky {_vec(cam.up)}\n"
        "  up y\n"
        f"  right -x*{_num(aspect)}\n"
        f"  angle {_num(hfov)}\n"
        f"  look_at {_vec(cam.look_at)}\n}}\n\n"
    )

    look_at = np.asarray(cam.look_at, dtype=np.float64)
    centre, radius = _scene_radius(scene, flat)
    for i, lt in enumerate(scene.lights):  # each kind writes its own (tessera/lights/)
        out.append(
            LIGHT_KINDS[lt.type].pov(
                lt, _LightContext(centre, radius, look_at, notes, f"lights[{i}]")
            )
        )
    out.append("\n")

    # Meshes: one declaration per distinct mesh (and smooth/closed variant).
    declared: dict[tuple[int, bool, bool], str] = {}
    for f in flat:
        if f.mesh < 0 or (f.mesh, f.smooth, f.closed) in declared:
            continue
        key = (f.mesh, f.smooth, f.closed)
        uv = getattr(f.data, "uvs", None) is not None and any(
            g.mesh == f.mesh and g.material.texture is not None for g in flat
        )
        declared[key] = _mesh_name(*key)
        out.append(_mesh2(declared[key], f.data, f.smooth, f.closed, uv, f.path))

    for f in flat:
        mat = f.material
        if f.mesh >= 0:
            kw, body = "object", declared[(f.mesh, f.smooth, f.closed)]
            textured = getattr(f.data, "uvs", None) is not None
            closed = f.closed
        else:
            kw, body = _geometry(f.shape)
            textured = True
            closed = _closed(f.shape)
        xf = "" if np.array_equal(f.matrix, np.eye(4)) else f"  {_matrix(f.matrix)}\n"
        transparent = max(mat.transparent) > 0
        interior = f"  interior {{ ior {_num(mat.ior)} }}\n" if transparent and closed else ""
        if transparent and closed and mat.ior != 1.0 and min(mat.transparent) < 1.0:
            notes.append(
                f"{f.path}: transparent {_show(mat.transparent)} < 1 with ior {mat.ior:g}: POV "
                "weights a totally internally reflected ray by 1, the spec by O_t"
            )
        if transparent and not closed:
            notes.append(
                f"{f.path}: transparent thin sheet: a ray passing through it does not count "
                "against POV's max_trace_level (it does against max_depth)"
            )
        shadow = ""
        if not img.shadows or transparent:
            shadow = "  no_shadow\n"
        out.append(f"// {f.path} ({f.shape.type})\n")
        out.append(
            f"{kw} {{ {body}\n{_texture(scene, mat, notes, f.path, textured)}{interior}{xf}{shadow}}}\n"
        )
        if transparent and img.shadows:
            out.append(
                f"{kw} {{ {body}  // opaque twin: casts the spec's opaque shadow\n"
                f"  pigment {{ rgb 0 }}\n{xf}  no_image no_reflection\n}}\n"
            )
    if notes:
        out.append("\n// Approximations:\n" + "".join(f"//   {n}\n" for n in notes))
    return PovExport("".join(out), notes, w, h)


def write_pov(scene: Scene, path: str | Path, **kwargs) -> PovExport:
    """Export ``scene`` to ``path`` (see :func:`export_pov`)."""
    exp = export_pov(scene, **kwargs)
    Path(path).write_text(exp.text, encoding="utf-8")
    return exp


def povray_command(
    pov: str | Path,
    out_png: str | Path,
    width: int,
    height: int,
    threads: int = 2,
    executable: str = "povray",
) -> list[str]:
    """The command line that renders an exported file like the peers benchmark."""
    return [
        executable,
        f"+I{pov}",
        f"+O{out_png}",
        "+FN",
        f"+W{width}",
        f"+H{height}",
        "-A",
        f"+WT{threads}",
        "-D",
        "-V",
        "-P",
        "File_Gamma=1.0",
    ]
