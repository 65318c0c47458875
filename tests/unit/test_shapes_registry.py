"""The registry of primitives (tessera/shapes/) is the one list of shapes: everything that
names shapes is derived from it, and the kernel's codes are generated from it, not kept
equal by hand."""

import re
import typing
from dataclasses import fields
from importlib import resources

from tessera import lights, shapes
from tessera.device import layout as L
from tessera.device import program
from tessera.scene import flat
from tessera.scene import model as M
from tessera.scene.compile import KernelFeatures


def test_names_codes_and_kinds_come_from_the_registry():
    # Codes are indices: the shipped shapes keep theirs, new ones are appended.
    assert shapes.NAMES[:6] == ("sphere", "box", "cylinder", "cone", "plane", "mesh")
    assert M.SHAPE_TYPES == shapes.NAMES
    assert flat.KINDS == shapes.NAMES
    assert L.SHAPE_CODES == {n: i for i, n in enumerate(shapes.NAMES)}
    union = {a.model_fields["type"].default for a in typing.get_args(M.Primitive)}
    assert union == set(shapes.NAMES)
    for s in shapes.SHAPES:  # its model has its type tag and is the scene format's
        assert s.model_class.model_fields["type"].default == s.name
        assert getattr(M, s.model_class.__name__) is s.model_class


def test_kernel_codes_are_generated_equal_to_the_host():
    src = program.kernel_source()
    got = {m[0].lower(): int(m[1]) for m in re.findall(r"#define SHAPE_([A-Z0-9_]+) (\d+)u", src)}
    assert got == L.SHAPE_CODES
    text = resources.files("tessera.kernels").joinpath("common/_types.cl").read_text()
    assert "#define SHAPE_" not in text  # only the generated block defines them


def test_every_shape_has_its_kernel_file_flag_and_cases():
    src = program.kernel_source()
    names = {f.name for f in fields(KernelFeatures)}
    root = resources.files("tessera.kernels")
    for s in shapes.SHAPES:
        assert s.kernel in program.SOURCES and root.joinpath(s.kernel).is_file()
        assert s.flag in names
        assert src.count(f"case SHAPE_{s.cl_name}:") >= 2  # object_intersect and object_occluded
        assert f"defined(TESSERA_HAS_{s.cl_name})" in src
    assert "@shape-" not in src  # every marker of dispatch.cl was replaced
    assert [f.name for f in fields(KernelFeatures)][: len(shapes.SHAPES)] == [
        s.flag for s in shapes.SHAPES
    ]


def test_dispatch_line_markers_point_back_at_the_file():
    src = program.kernel_source()
    disp = (
        resources.files("tessera.kernels").joinpath("shapes/dispatch.cl").read_text().splitlines()
    )
    for m in re.finditer(r'#line (\d+) "shapes/dispatch.cl"\n(.*)\n', src):
        assert disp[int(m[1]) - 1] == m[2]


def _own_cl(s) -> str:
    root = resources.files("tessera.kernels")
    return root.joinpath(s.kernel).read_text()


def test_texture_uv_cases_come_from_the_shapes():
    src = program.kernel_source()
    body = src[src.index("inline void texture_uv(") :]
    body = body[: body.index("\n}\n")]
    for s in shapes.SHAPES:
        call = f"shape_{s.name}_uv(ob, p, n, &u, &v);"
        assert (f"case SHAPE_{s.cl_name}:" in body) == s.cl_uv
        assert (call in body) == s.cl_uv
        if s.cl_uv:  # defined in the shape's own file, before texture_uv
            assert f"inline void shape_{s.name}_uv(const __global Object* ob" in _own_cl(s)
            assert src.index(f"inline void shape_{s.name}_uv(") < src.index(
                "inline void texture_uv("
            )


def test_each_shape_s_kernel_code_is_in_its_own_file():
    """The registry names entry points; the code is in kernels/shapes/<name>.cl, never in
    a Python string: every string a Shape record holds is a name or a path."""
    src = program.kernel_source()
    for s in shapes.SHAPES:
        own = _own_cl(s)
        assert f"inline vmask shape_{s.name}_hit(const __global Object* ob" in own
        assert f"inline vmask shape_{s.name}_occluded(const __global Object* ob" in own
        assert (f"inline v3 shape_{s.name}_hit_normal(" in own) == s.cl_hit_normal
        assert shapes.HIT_CALL.format(name=s.name) in src
        assert shapes.OCCLUDED_CALL.format(name=s.name) in src
        strings = [getattr(s, f.name) for f in fields(s) if isinstance(getattr(s, f.name), str)]
        strings += list(s.kernel_deps)
        for text in strings:
            assert not any(c in text for c in ";(){}="), (s.name, text)


def test_light_codes_and_types_come_from_the_light_registry():
    assert lights.NAMES[:3] == ("point", "directional", "spot")  # the shipped codes
    assert M.LIGHT_TYPES == lights.NAMES
    union = {a.model_fields["type"].default for a in typing.get_args(typing.get_args(M.Light)[0])}
    assert union == set(lights.NAMES)
    assert L.LIGHT_CODES == {n: i for i, n in enumerate(lights.NAMES)}
    src = program.kernel_source()
    got = {m[0].lower(): int(m[1]) for m in re.findall(r"#define LIGHT_([A-Z0-9_]+) (\d+)u", src)}
    assert got == L.LIGHT_CODES
    assert (
        "#define LIGHT_"
        not in resources.files("tessera.kernels").joinpath("common/_types.cl").read_text()
    )
    names = {f.name for f in fields(KernelFeatures)}
    for k in lights.LIGHTS:
        assert k.model_class.model_fields["type"].default == k.name
        assert getattr(M, k.model_class.__name__) is k.model_class  # the format's name
        assert k.flag in names and f"defined(TESSERA_HAS_{k.cl_name})" in src
