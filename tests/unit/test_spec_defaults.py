"""Every default of the scene model (tessera.scene.model) against the text of the spec
(docs/scene-format.md).

The reference renderer, the compiler and the exporter all read the pydantic model's
defaults, so an image test cannot see a default that drifted from the spec (changing
``Material.shininess`` from 32 to 16 passed every image test): the expected values here
come from the spec's text only. The ``key | default | meaning`` tables and the shapes'
``keys (defaults)`` table are parsed; defaults the spec states in prose are a hand-written
table that cites the spec's line and reads the value from that line. Every field of a
model the spec describes is either checked against the spec or named below as a Tessera
extension (whose defaults docs/scene-format-notes.md documents), so a new field cannot
slip in unlisted.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest
from pydantic import BaseModel
from pydantic_core import PydanticUndefined
from tessera.scene import model as M
from tessera.scene.flat import resolve_material

SPEC = Path(__file__).resolve().parents[2] / "docs" / "scene-format.md"
LINES = SPEC.read_text().splitlines()

REQUIRED = object()  # the spec says "required"


def _literal(text: str) -> Any:
    """A default as the spec writes it: JSON, or `none` (an empty list of operations)."""
    text = text.strip()
    if text == "none":
        return ()
    if text == "required":
        return REQUIRED
    value = json.loads(text)
    return tuple(value) if isinstance(value, list) else value


def _tables(header: str) -> dict[str, list[tuple[int, list[str]]]]:
    """Rows (line number, cells) of every table with ``header``, by the ``##`` section above."""
    out: dict[str, list[tuple[int, list[str]]]] = {}
    section, in_table = "", False
    for n, line in enumerate(LINES, start=1):
        if line.startswith("## "):
            section = line[3:].strip()
        if line.strip() == header:
            in_table = True
            out.setdefault(section, [])
            continue
        if in_table and line.startswith("|"):
            if not line.startswith("|---"):
                out[section].append((n, [c.strip() for c in line.strip("|").split("|")]))
        else:
            in_table = False
    return out


def _default(model: type[BaseModel], name: str) -> Any:
    field = model.model_fields[name]
    if field.is_required():
        return REQUIRED
    if field.default_factory is not None:
        return field.default_factory()
    assert field.default is not PydanticUndefined
    return field.default


def _same(got: Any, want: Any) -> bool:
    if want is REQUIRED or got is REQUIRED:
        return got is want
    if isinstance(want, tuple) or isinstance(got, tuple | list):
        return tuple(got) == tuple(want) and all(type(g) is not bool for g in got)
    if isinstance(want, bool) or isinstance(got, bool):
        return got is want
    return got == want and type(got) is not bool


# -------------------------------------------------------------------- the spec's tables

KEY_TABLES = _tables("| key | default | meaning |")
SECTION_MODEL = {
    "Top level": M.Scene,
    "Image": M.Image,
    "Materials": M.Material,
    "Animation (a Tessera extension of version 1)": M.Animation,
}


def _table_entries() -> list[tuple[str, type[BaseModel], str, Any]]:
    """(citation, model, field, the spec's default) for every ``key | default`` row."""
    entries = []
    assert set(KEY_TABLES) == set(SECTION_MODEL), KEY_TABLES.keys()
    for section, rows in KEY_TABLES.items():
        model = SECTION_MODEL[section]
        for n, (key, default, _meaning) in rows:
            keys = [k.strip() for k in key.split(",")]
            cite = f"scene-format.md:{n}"
            if len(keys) > 1:  # "width, height | 640, 480"
                values = [_literal(v) for v in default.split(",")]
                entries += [(cite, model, k, v) for k, v in zip(keys, values, strict=True)]
            elif default.startswith("see "):  # "image | see Image": that section's defaults
                entries.append((cite, model, key, SECTION_MODEL[default[4:]]()))
            elif re.fullmatch(r"(\w+=)+[\d.]+", default):  # "ka=kd=ks=1"
                *names, value = default.split("=")
                for name in names:
                    entries.append((cite, M.Coefficients, name, float(value)))
                entries.append((cite, model, key, M.Coefficients()))
            elif default == "= diffuse":  # O_a = O_d: the model says so with None
                entries.append((cite, model, key, None))
            else:
                entries.append((cite, model, key, _literal(default)))
    return entries


def _shape_entries() -> list[tuple[str, type[BaseModel], str, Any]]:
    """(citation, model, field, default) from the ``type | keys (defaults)`` table."""
    (rows,) = _tables("| type | keys (defaults) | surface |").values()
    models = {
        "sphere": M.Sphere,
        "box": M.Box,
        "cylinder": M.Cylinder,
        "cone": M.Cone,
        "plane": M.Plane,
    }
    entries = []
    for n, (kind, keys, _surface) in rows:
        for name, value in re.findall(r"(\w+) (\[[^\]]*\]|-?[\d.]+|true|false)", keys):
            entries.append((f"scene-format.md:{n}", models[kind], name, _literal(value)))
    assert {m for _, m, _, _ in entries} == set(models.values())
    return entries


# Defaults the spec states in its prose: (line, the text of that line with the default as
# its group, model, field).
PROSE = [
    (52, r"`(eye)` \(point\)", M.Camera, "eye"),
    (52, r"`(look_at)` \(point", M.Camera, "look_at"),
    (53, r"default (\[0,1,0\])\)", M.Camera, "up"),
    (54, r"0 < fov_y < 180, default (\d+)\)", M.Camera, "fov_y"),
    (81, r"`attenuation` \[c1, c2, c3\] \(default (\[1,0,0\])\)", M.PointLight, "attenuation"),
    (86, r"`attenuation` as for point", M.SpotLight, "attenuation"),  # the point light's
    (104, r"repeat \(default (\[1, 1\]), each > 0\)", M.TextureRef, "repeat"),
    (104, r"blend \(0 to 1, default (\d+)\)", M.TextureRef, "blend"),
    (104, r'filter ("nearest") \(default\)', M.TextureRef, "filter"),
    (120, r"`transform` \(list of operations, default (none)\)", M.Sphere, "transform"),
    (148, r"stated; default (false), so a mesh is a thin sheet", M.Mesh, "closed"),
]


def _prose_entries() -> list[tuple[str, type[BaseModel], str, Any]]:
    entries = []
    for n, pattern, model, name in PROSE:
        m = re.search(pattern, LINES[n - 1])
        assert m, f"scene-format.md:{n} no longer says {pattern!r}: {LINES[n - 1]!r}"
        if model is M.SpotLight:
            value = _default(M.PointLight, "attenuation")
        elif name in ("eye", "look_at"):
            value = REQUIRED  # no default given: the camera must name them
        else:
            value = _literal(m.group(1))
        entries.append((f"scene-format.md:{n}", model, name, value))
    return entries


ENTRIES = _table_entries() + _shape_entries() + _prose_entries()


@pytest.mark.parametrize(
    ("cite", "model", "name", "want"),
    ENTRIES,
    ids=[f"{m.__name__}.{n}" for _, m, n, _ in ENTRIES],
)
def test_default_is_the_specs(cite: str, model: type[BaseModel], name: str, want: Any) -> None:
    got = _default(model, name)
    assert _same(got, want), f"{model.__name__}.{name} defaults to {got!r}; {cite} says {want!r}"


def test_the_tables_were_read() -> None:
    """The parser found the rows it should (a broken parse must not pass as 'no rows')."""
    assert len(_table_entries()) >= 9 + 9 + 8 + 3
    assert len(_shape_entries()) == 2 + 2 + 4 + 4 + 2


# Fields of these models that the spec gives no default for, with the reason.
EXTENSIONS = {
    M.Camera: {"aperture", "focal_distance", "name"},  # thin lens (docs/scene-format-notes.md)
    M.Scene: {"animation"},  # docs/scene-format.md, Animation (a Tessera extension)
    M.PointLight: {"name"},  # names: docs/scene-format.md, Animation
    M.SpotLight: {"name"},
    M.Image: {
        "sampling",
        "transmission",
        "quality",
        "budget_ms",
        "passes",
    },  # passes: Passes section
    M.SpotLight: {"penumbra"},  # the spec gives its range only; 0 is a hard edge
    M.Mesh: {"file", "part", "vertices", "faces", "normals", "uvs", "smooth"},  # one of file/inline
    # part: one piece of a glTF/OBJ file, written by the expansion (scene-format-notes.md)
}
SPEC_MODELS = [
    M.Scene,
    M.Camera,
    M.Image,
    M.Coefficients,
    M.PointLight,
    M.SpotLight,
    M.Material,
    M.TextureRef,
    M.Sphere,
    M.Box,
    M.Cylinder,
    M.Cone,
    M.Plane,
    M.Mesh,
    M.Animation,
]
# Fields that exist on every object (checked once, on the sphere) or are the type tag, or
# are required by their light's description.
COMMON = {"type", "transform", "material", "name"}
REQUIRED_BY_TEXT = {
    M.PointLight: {"position", "color"},
    M.SpotLight: {"position", "direction", "color", "angle"},
    M.TextureRef: {"image"},
}


@pytest.mark.parametrize("model", SPEC_MODELS, ids=lambda m: m.__name__)
def test_every_field_is_checked_or_listed(model: type[BaseModel]) -> None:
    checked = {n for _, m, n, _ in ENTRIES if m is model}
    listed = EXTENSIONS.get(model, set()) | REQUIRED_BY_TEXT.get(model, set())
    rest = set(model.model_fields) - checked - listed - COMMON
    assert not rest, f"{model.__name__}: {sorted(rest)} neither checked against the spec nor listed"
    for name in REQUIRED_BY_TEXT.get(model, set()):
        assert model.model_fields[name].is_required(), f"{model.__name__}.{name} should be required"


def test_object_defaults_are_shared() -> None:
    """`transform` and `material` default the same way on every object (spec line 120)."""
    for model in (M.Sphere, M.Box, M.Cylinder, M.Cone, M.Plane, M.Mesh):
        assert _default(model, "transform") == ()
        assert _default(model, "material") is None
    assert _default(M.Group, "transform") == () and _default(M.Group, "children") == []


def test_an_object_without_material_gets_all_defaults() -> None:
    """Spec line 106: "An object without a material gets the default material (all
    defaults)" — the one resolution the compiler, the exporter and the reference share."""
    assert "gets the default material (all defaults)" in LINES[105]
    scene = M.Scene(camera={"eye": (0, 0, 5), "look_at": (0, 0, 0)}, objects=[{"type": "sphere"}])
    mat = resolve_material(scene, None)
    for cite, model, name, want in ENTRIES:
        if model is M.Material:
            assert _same(getattr(mat, name), want), (name, cite)


NOTES = Path(__file__).resolve().parents[2] / "docs" / "scene-format-notes.md"


def test_the_spot_penumbra_default_is_stated_and_is_a_hard_edge() -> None:
    """The spec gives `penumbra` a range but no default; docs/scene-format-notes.md states
    it, and the model, the kernel's record and the reference renderer follow the note: every
    spot of the tests, examples and course data sets it, so only this test sees it."""
    import numpy as np
    from tessera.lights.spot import spot_factor

    m = re.search(r"`penumbra` defaults to ([0-9.]+)", NOTES.read_text())
    assert m, "docs/scene-format-notes.md no longer states the spot penumbra's default"
    stated = float(m.group(1))
    assert _default(M.SpotLight, "penumbra") == stated
    spot = M.SpotLight(position=(0, 0, 0), direction=(0, 0, -1), color=(1, 1, 1), angle=20)
    assert spot.penumbra == stated
    # a hard edge: full light just inside the cone, none just outside
    inside = np.array([[np.sin(np.radians(19.9)), 0.0, -np.cos(np.radians(19.9))]])
    outside = np.array([[np.sin(np.radians(20.1)), 0.0, -np.cos(np.radians(20.1))]])
    assert spot_factor((0, 0, -1), inside, spot.angle, spot.penumbra)[0] == 1.0
    assert spot_factor((0, 0, -1), outside, spot.angle, spot.penumbra)[0] == 0.0
