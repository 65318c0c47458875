"""Loading texture images for a scene (OpenImageIO), from embedded base64 data, from a
path relative to the scene file's folder (command line) or from the server's texture
folder (HTTP; never outside it). Images become float32 (h, w, 3) arrays in [0, 1]:
8-bit texels are divided by 255, no transfer curve is undone (the course convention).

Work is bounded before it is spent:

* only textures that a material of some object uses are decoded (the others' headers
  are read, to refuse what is not an image or is past the budget, and they get a
  1 x 1 black stand-in, so the compiled texture table keeps its indices);
* an image's header is read first and the decode refused (``LimitError`` naming the
  texture) when its decoded size is past a per-texture or a per-scene budget;
* the decode itself can run elsewhere: the service installs a decoder
  (:func:`set_decoder`) that runs it in a worker process with a memory limit.
"""

from __future__ import annotations

import base64
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FieldError, LimitError, SceneError
from .flat import flatten
from .model import Scene

MAX_PATH_CHARS = 1024
"""Longest texture ``path`` looked up on disk (longer ones are refused, not stat'ed)."""


@dataclass(frozen=True)
class TextureBudget:
    """Largest decoded size (bytes of float32 texels) of one texture and of one scene's."""

    per_texture: int | None = None
    per_scene: int | None = None


@dataclass(frozen=True)
class TextureJob:
    """One texture to decode: embedded bytes or a resolved file, with its JSON path."""

    where: str
    data: bytes | None = None
    path: str | None = None
    used: bool = True  # an unused texture's header is checked; it is never decoded


Decoder = Callable[[list[TextureJob], TextureBudget, bool], list[Any]]
"""(textures, budget, want pixels) -> pixels (or header sizes when not wanted), in order."""

_decoder: Decoder | None = None
_budget = TextureBudget()


def set_decoder(decoder: Decoder | None, budget: TextureBudget | None = None) -> None:
    """Install where :func:`load_textures` decodes (the service: a worker process) and the
    budget it enforces; ``None`` decodes in this process."""
    global _decoder, _budget
    _decoder = decoder
    if budget is not None:
        _budget = budget


def decode_image_bytes(data: bytes, where: str) -> np.ndarray:
    with tempfile.NamedTemporaryFile(suffix=_sniff(data)) as f:
        f.write(data)
        f.flush()
        return read_texture_file(f.name, where, label=_embedded(data))


def _sniff(data: bytes) -> str:
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return ".png"
    if data[:3] == b"\xff\xd8\xff":
        return ".jpg"
    if data[:4] in (b"II*\x00", b"MM\x00*"):
        return ".tif"
    if data[:4] == b"\x76\x2f\x31\x01":
        return ".exr"
    if data[:6] in (b"GIF87a", b"GIF89a"):
        return ".gif"
    return ".bin"


def _embedded(data: bytes) -> str:
    kind = _sniff(data)[1:].upper()
    return "the embedded image" if kind == "BIN" else f"the embedded {kind} image"


MAX_DECODE_RATIO = 1 << 17
"""Most decoded bytes (float32 texels) an image may claim per byte of its file. Deflate
(PNG, TIFF, the ZIP codecs of EXR) expands at most 1032:1; at one bit per texel decoded
to three float32 channels that is about 99,000:1. A header claiming more than its bytes
can hold is corrupt or hostile and refused before its decode is allocated."""


def _named(path: str | os.PathLike, label: str | None) -> str:
    """How errors name an image: ``label`` (an embedded one), else its file's name (never
    the server's folders)."""
    return label or f"texture image {Path(path).name}"


def _clear_error() -> None:
    """Drop OpenImageIO's pending error: its text names server paths, and for a corrupt
    file it can hold raw header bytes that the binding fails to decode as UTF-8."""
    import OpenImageIO as oiio

    try:
        oiio.geterror()
    except Exception:  # noqa: BLE001 - a message that is not UTF-8 is dropped all the same
        pass


def _open(path: str | os.PathLike, where: str, label: str | None = None) -> Any:
    import OpenImageIO as oiio

    try:
        inp = oiio.ImageInput.open(str(path))
    except MemoryError:
        raise
    except Exception:  # noqa: BLE001 - the binding raises decoding its own error text
        inp = None
    if inp is None:
        _clear_error()
        what = _named(path, label)
        raise SceneError(
            [
                FieldError(
                    where,
                    f"cannot read {what}: not a known image format, or its header is corrupt",
                )
            ]
        )
    return inp


def decoded_bytes(spec: Any) -> int:
    """Bytes the decode of an image with this OIIO spec takes (float32, >= 3 channels)."""
    return (
        int(spec.width)
        * int(spec.height)
        * max(1, int(getattr(spec, "depth", 1) or 1))
        * max(3, int(spec.nchannels))
        * 4
    )


def _checked_size(inp: Any, path: str | os.PathLike, where: str, label: str | None) -> int:
    """The decoded size of an open image, refused when its header is not a picture
    (no pixels, no channels) or claims more than the file's bytes can hold."""
    spec = inp.spec()
    what = _named(path, label)
    if min(int(spec.width), int(spec.height), int(spec.nchannels)) <= 0:
        raise SceneError(
            [
                FieldError(
                    where,
                    f"cannot read {what}: its header gives "
                    f"{spec.width} x {spec.height} texels of {spec.nchannels} channels",
                )
            ]
        )
    size = decoded_bytes(spec)
    try:
        have = os.path.getsize(path)
    except OSError:
        have = 0
    if size > MAX_DECODE_RATIO * max(have, 1):
        raise SceneError(
            [
                FieldError(
                    where,
                    f"cannot read {what}: its header claims {spec.width} x "
                    f"{spec.height} texels ({size} bytes decoded), more than its {have} bytes "
                    f"can hold",
                )
            ]
        )
    return size


def check_budget(where: str, size: int, budget: TextureBudget) -> None:
    if budget.per_texture is not None and size > budget.per_texture:
        raise LimitError(
            [
                FieldError(
                    where,
                    f"the texture decodes to {size} bytes, above this server's per-texture "
                    f"limit of {budget.per_texture} bytes",
                )
            ]
        )


def read_texture_file(
    path: str | os.PathLike,
    where: str,
    budget: TextureBudget | None = None,
    *,
    label: str | None = None,
) -> np.ndarray:
    """The image's texels as float32 (h, w, 3). ``label`` names it in errors (default: the
    file's name)."""
    import OpenImageIO as oiio

    inp = _open(path, where, label)
    try:
        check_budget(where, _checked_size(inp, path, where, label), budget or _budget)
        try:
            px = inp.read_image(oiio.FLOAT)  # every channel, as float (8-bit: v / 255)
        except MemoryError:
            raise
        except Exception:  # noqa: BLE001 - the binding's own failures, as for open
            px = None
    finally:
        inp.close()
    if px is None:
        _clear_error()
        what = _named(path, label)
        raise SceneError(
            [
                FieldError(
                    where,
                    f"cannot decode {what}: its pixel data is corrupt or cut short",
                )
            ]
        )
    px = np.asarray(px, dtype=np.float32)
    if px.ndim == 2:
        px = px[:, :, None]
    if px.ndim == 4:  # a volume: its first slice
        px = px[0]
    if px.shape[2] == 1:
        px = np.repeat(px, 3, axis=2)
    elif px.shape[2] == 2:
        px = np.repeat(px[:, :, :1], 3, axis=2)
    return np.ascontiguousarray(px[:, :, :3])


def header_size(job: TextureJob) -> int:
    """Decoded size of a texture from its header alone (the image is not decoded)."""
    if job.data is not None:
        with tempfile.NamedTemporaryFile(suffix=_sniff(job.data)) as f:
            f.write(job.data)
            f.flush()
            label = _embedded(job.data)
            inp = _open(f.name, job.where, label)
            try:
                return _checked_size(inp, f.name, job.where, label)
            finally:
                inp.close()
    inp = _open(job.path, job.where)  # type: ignore[arg-type]
    try:
        return _checked_size(inp, job.path, job.where, None)  # type: ignore[arg-type]
    finally:
        inp.close()


def decode_jobs(jobs: list[TextureJob], budget: TextureBudget, want: bool) -> list[Any]:
    """Check every header against the budget (per texture, and the used ones in total)
    before decoding any; then decode the used ones (``want``: return their pixels, None
    for unused ones; else only prove they decode and return the sizes). This is what a
    worker process runs."""
    sizes = []
    for job in jobs:
        size = header_size(job)
        check_budget(job.where, size, budget)
        sizes.append(size)
    total = sum(size for job, size in zip(jobs, sizes, strict=True) if job.used)
    if budget.per_scene is not None and total > budget.per_scene:
        raise LimitError(
            [
                FieldError(
                    "textures",
                    f"the used textures decode to {total} bytes together, above this server's "
                    f"per-scene limit of {budget.per_scene} bytes",
                )
            ]
        )
    out: list[Any] = []
    for job, size in zip(jobs, sizes, strict=True):
        if not job.used:
            out.append(None if want else size)
            continue
        if job.data is not None:
            px = decode_image_bytes(job.data, job.where)
        else:
            px = read_texture_file(job.path, job.where, budget)  # type: ignore[arg-type]
        out.append(px if want else size)
        del px
    return out


def resolve_inside(base: str | os.PathLike, rel: str, where: str) -> Path:
    """``base / rel``, refusing anything that resolves outside ``base``."""
    if "\0" in rel:
        raise SceneError([FieldError(where, "texture path contains a NUL character")])
    if len(rel) > MAX_PATH_CHARS:
        raise SceneError(
            [FieldError(where, f"texture path is longer than {MAX_PATH_CHARS} characters")]
        )
    try:
        root = Path(base).resolve()
        p = (root / rel).resolve()
        if root != p and root not in p.parents:
            raise SceneError(
                [FieldError(where, "texture path resolves outside the texture folder")]
            )
        found = p.is_file()
    except (OSError, ValueError):
        raise SceneError([FieldError(where, "texture path cannot be looked up")]) from None
    if not found:
        raise SceneError([FieldError(where, f"texture file not found: {rel}")])
    return p


def used_textures(scene: Scene) -> set[str]:
    """Names of the textures a material of some primitive uses (named or inline): from the
    flat scene's materials, so a scene of the bulk fast path (whose primitives live only
    in its columns, ``scene.objects`` empty) counts its own."""
    return {m.texture.image for m in flatten(scene).materials if m.texture is not None}


def texture_jobs(
    scene: Scene, *, scene_dir: str | None = None, texture_dir: str | None = None
) -> list[tuple[str, TextureJob]]:
    """(name, what to read) of every texture, base64 decoded and paths resolved; the
    ones no material of an object uses are marked unused (header only)."""
    used = used_textures(scene)
    out = []
    for name, tex in scene.textures.items():
        where = f"textures.{name}"
        if tex.data is not None:
            try:
                raw = base64.b64decode(tex.data, validate=True)
            except ValueError:
                raise SceneError([FieldError(where + ".data", "not valid base64")]) from None
            out.append((name, TextureJob(where + ".data", data=raw, used=name in used)))
        else:
            base = texture_dir or scene_dir
            if base is None:
                raise SceneError(
                    [
                        FieldError(
                            where + ".path", "texture paths need a texture folder (none configured)"
                        )
                    ]
                )
            p = resolve_inside(base, tex.path, where + ".path")  # type: ignore[arg-type]
            out.append((name, TextureJob(where + ".path", path=str(p), used=name in used)))
    return out


def _run(jobs: list[TextureJob], budget: TextureBudget, want: bool) -> list[Any]:
    if _decoder is not None:
        return _decoder(jobs, budget, want)
    return decode_jobs(jobs, budget, want)


def load_textures(
    scene: Scene,
    *,
    scene_dir: str | None = None,
    texture_dir: str | None = None,
    budget: TextureBudget | None = None,
) -> dict[str, np.ndarray]:
    """The scene's textures as float32 (h, w, 3): the used ones decoded (within ``budget``,
    else the installed one), every other one (its header checked) a 1 x 1 black stand-in.
    Paths resolve against ``texture_dir`` when given (server), else ``scene_dir`` (command
    line)."""
    jobs = texture_jobs(scene, scene_dir=scene_dir, texture_dir=texture_dir)
    pixels = _run([job for _, job in jobs], budget or _budget, want=True) if jobs else []
    out = {name: np.zeros((1, 1, 3), np.float32) for name in scene.textures}
    for (name, _), px in zip(jobs, pixels, strict=True):
        if px is not None:
            out[name] = px
    return out
