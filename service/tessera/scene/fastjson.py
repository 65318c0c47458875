"""Typed JSON decoding of big Tessera scenes straight into the bulk path.

``json.loads`` of a million-object scene builds a million dicts (0.9 s), and the bulk
path then reads them key by key (1.4 s). msgspec decodes the same bytes into small typed
structs in C (0.3 s), checking on the way what the model checks by type: unknown keys,
strings or booleans where numbers go, vectors of the wrong length, an unknown object
type. The structs then go through the same bulk path (``scene/bulk.py``), which checks the
value rules (radius > 0, min < max, ...) as arrays.

Like the bulk path this only ever accepts: any document it does not take exactly (a
decoding error, a rule broken, an object it leaves to the model) returns None and the
caller parses the text with ``json`` and validates it through the model, which words the
error. Everything but ``objects`` is validated by the model from its own JSON text.
"""

from __future__ import annotations

from typing import Any, ClassVar, Union

import msgspec

from ..shapes import SHAPES
from . import model as M
from .gcpause import gc_paused

FAST_MIN_BYTES = 256 * 1024  # smaller documents: json + the model are as fast

Vec3 = tuple[float, float, float]
MaterialRef = Union[str, dict, None]  # noqa: UP007  (validated by the bulk path)


class _Obj(msgspec.Struct, forbid_unknown_fields=True, tag_field="type", omit_defaults=True):
    KIND: ClassVar[str] = ""


# The analytic shapes' structs, from their bulk form in the registry (tessera/shapes/:
# ``bulk_fields``, in that order, then material and transform). A shape without one is not
# in the union, so a document holding it takes the json + model path.
_JSON_TYPES: dict[str, Any] = {"num": float, "vec3": Vec3, "bool": bool}


def _struct(shape) -> type:
    fields = [
        (name, _JSON_TYPES[kind], default) for name, (kind, default) in shape.bulk_fields.items()
    ]
    fields += [("material", MaterialRef, None), ("transform", list[dict], [])]
    return msgspec.defstruct(
        shape.model_class.__name__,
        fields,
        bases=(_Obj,),
        tag=shape.name,
        namespace={"KIND": shape.name},
        module=__name__,
    )


_SHAPE_STRUCTS: tuple[type, ...] = tuple(_struct(s) for s in SHAPES if s.bulk_fields)
globals().update({t.__name__: t for t in _SHAPE_STRUCTS})  # fastjson.Sphere, ... as before


class Mesh(_Obj, tag="mesh"):  # validated object by object by the model (meshes are few)
    KIND: ClassVar[str] = "mesh"
    file: Any = None
    part: Any = None
    vertices: Any = None
    faces: Any = None
    normals: Any = None
    uvs: Any = None
    smooth: Any = False
    closed: Any = False
    material: Any = None
    transform: list[dict] = []


class Group(_Obj, tag="group"):
    KIND: ClassVar[str] = "group"
    transform: list[dict] = []
    children: list[Object] = []


Object = Union[(*_SHAPE_STRUCTS, Mesh, Group)]  # noqa: UP007


class _Doc(msgspec.Struct, forbid_unknown_fields=True):
    objects: list[Object] = []
    version: msgspec.Raw = msgspec.Raw(b"")
    camera: msgspec.Raw = msgspec.Raw(b"")
    image: msgspec.Raw = msgspec.Raw(b"")
    ambient: msgspec.Raw = msgspec.Raw(b"")
    coefficients: msgspec.Raw = msgspec.Raw(b"")
    lights: msgspec.Raw = msgspec.Raw(b"")
    materials: msgspec.Raw = msgspec.Raw(b"")
    textures: msgspec.Raw = msgspec.Raw(b"")


_decoder: msgspec.json.Decoder | None = None
_REST = ("version", "camera", "image", "ambient", "coefficients", "lights", "materials", "textures")


def try_fast(text: str | bytes) -> M.Scene | None:
    """The scene decoded typed and flattened by the bulk path, or None (see the module)."""
    global _decoder
    if len(text) < FAST_MIN_BYTES:
        return None
    if _decoder is None:
        _decoder = msgspec.json.Decoder(_Doc)
    from .bulk import BULK_MIN, attach_flat

    with gc_paused():
        try:
            doc = _decoder.decode(text)
        except (msgspec.DecodeError, msgspec.ValidationError, RecursionError):
            return None  # RecursionError: nesting past msgspec's limit; the text path words it
        if len(doc.objects) < BULK_MIN and not any(type(o) is Group for o in doc.objects):
            return None
        rest = (
            b"{"
            + b",".join(
                b'"' + k.encode() + b'":' + bytes(getattr(doc, k))
                for k in _REST
                if bytes(getattr(doc, k))
            )
            + b"}"
        )
        return attach_flat(rest, doc.objects)
