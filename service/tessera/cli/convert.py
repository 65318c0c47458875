"""``tessera convert``: write the Tessera scene equivalent to a Brown CSCI 1230 scenefile,
or to a model file (glTF 2.0 .glb/.gltf, OBJ with its MTL materials, PLY).

    tessera convert IN.json -o OUT.json [--stage intersect|illuminate] [--embed-textures]
                    [--course-settings KEY=VALUE[,KEY=VALUE...]] [--width W] [--height H]
    tessera convert model.glb -o OUT.json [--width W] [--height H]

A model file becomes the scene ``tessera render model.glb`` renders
(:mod:`tessera.formats.model_file`): its parts as mesh objects naming the file, its
materials, its embedded images as base64 textures; the file's paths are written relative
to OUT's folder, which must hold the model (no path leaves a scene's folder).

Without ``--stage`` the stage is inferred where the file's location names one
(a folder ``intersect/`` or ``illuminate/`` among its parents, not both), and the
output says so; an explicit ``--stage`` always wins.  ``--course-settings``
changes the course's switches on top of the stage (:mod:`tessera.formats.cs1230.settings`).

The course scenefile is converted by :func:`tessera.formats.cs1230.convert_cs1230` and
the result validated by the scene model before anything is written; each
problem is printed as ``path: message`` (course paths such as
``groups[0].primitives[2].type``), exit status 2.  Textures (``textureFile``,
relative to the scene file's grandparent folder, as the course resolves them)
are written as paths relative to OUT's folder, so ``tessera render OUT.json``
finds them; a texture outside that folder needs ``--embed-textures`` (base64
in the scene, which then stands alone).  ``-o -`` writes to stdout (paths
relative to the current folder).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..errors import FieldError, SceneError
from ..formats.cs1230 import STAGES, convert_cs1230, is_cs1230
from ..formats.cs1230.importer import DEFAULT_HEIGHT, DEFAULT_STAGE, DEFAULT_WIDTH
from ..formats.cs1230.settings import infer_stage, parse_course_settings, valid_keys
from ..scene.parse import loads_json, parse_scene
from . import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from ._args import positive
from ._report import scene_errors


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "convert",
        help="convert a CS1230 course scenefile or a glTF/OBJ/PLY model to a Tessera scene",
        description="Convert a Brown CSCI 1230 JSON scenefile (globalData, cameraData, groups, "
        "templateGroups) to the equivalent Tessera scene, with the render settings of a course "
        "stage.",
    )
    p.add_argument(
        "input", metavar="IN", help="the CS1230 scenefile, or a .glb/.gltf/.obj/.ply model"
    )
    p.add_argument(
        "-o",
        "--output",
        required=True,
        metavar="OUT.json",
        help="Tessera scene to write; '-' = stdout",
    )
    p.add_argument(
        "--stage",
        choices=tuple(STAGES),
        help=f"render as this course stage did (default: the stage the file's folder names, "
        f"else {DEFAULT_STAGE}); a stage renders a lens as a pinhole unless depth-of-field=on",
    )
    p.add_argument(
        "--course-settings",
        metavar="KEY=VALUE[,KEY=VALUE...]",
        help="the course's switches on top of the stage: " + valid_keys(),
    )
    p.add_argument(
        "--embed-textures",
        action="store_true",
        help="embed the texture files as base64 (the scene then needs no files beside it)",
    )
    p.add_argument("--width", type=positive, metavar="W", help="default 1024 (a model: 640)")
    p.add_argument(
        "--height",
        type=positive,
        metavar="H",
        help="default 768 (a model: 480, or its camera's aspect ratio)",
    )
    p.set_defaults(func=run)


def _count_shapes(objects: list[dict]) -> int:
    return sum(_count_shapes(o["children"]) if o["type"] == "group" else 1 for o in objects)


def _relocated(scene: dict, src_dir: Path, out_dir: Path) -> dict:
    """``scene``'s file paths (relative to ``src_dir``) made relative to ``out_dir``;
    SceneError when one would leave it."""
    if src_dir == out_dir:
        return scene

    def move(rel: str, where: str) -> str:
        p = (src_dir / rel).resolve()
        if out_dir not in p.parents:
            raise SceneError(
                [FieldError(where, f"{rel} lies outside the output's folder {out_dir}")]
            )
        return p.relative_to(out_dir).as_posix()

    def walk(objs: list, prefix: str) -> None:
        for i, o in enumerate(objs):
            if o.get("type") == "group":
                walk(o["children"], f"{prefix}[{i}].children")
            elif o.get("file") is not None:
                o["file"] = move(o["file"], f"{prefix}[{i}].file")

    walk(scene["objects"], "objects")
    for name, t in scene.get("textures", {}).items():
        if t.get("path") is not None:
            t["path"] = move(t["path"], f"textures.{name}.path")
    return scene


def _write_scene(scene: dict, output: str) -> int | None:
    """Write ``scene`` as JSON to ``output`` (``-``: stdout). The exit status where the
    command is done (written to stdout, or the file could not be written); None after
    writing the file, for the caller to say what it wrote."""
    text = json.dumps(scene, indent=2) + "\n"
    if output == "-":
        sys.stdout.write(text)
        return EXIT_OK
    try:
        Path(output).write_text(text)
    except OSError as e:
        print(f"tessera convert: cannot write {output}: {e.strerror or e}", file=sys.stderr)
        return EXIT_FAILURE
    return None


def _convert_model(args: argparse.Namespace, src: Path) -> int:
    from ..formats.model_file import scene_for_model

    to_stdout = args.output == "-"
    out_dir = Path.cwd().resolve() if to_stdout else Path(args.output).resolve().parent
    notes: list[str] = []
    try:
        scene = scene_for_model(src, width=args.width, height=args.height, notes=notes)
        data = _relocated(scene.model_dump(mode="json"), src.resolve().parent, out_dir)
        parse_scene(data)
    except SceneError as e:
        return scene_errors("convert", "cannot convert", str(src), e.errors, count=True)
    for n in notes:
        print(f"tessera convert: note: {n}", file=sys.stderr)
    if (status := _write_scene(data, args.output)) is not None:
        return status
    n_obj = _count_shapes(data["objects"])
    print(
        f"tessera convert: wrote {args.output} ({n_obj} mesh part{'s' if n_obj != 1 else ''}, "
        f"{len(data['materials'])} material(s), {len(data['lights'])} light(s), "
        f"{len(data.get('textures', {}))} texture(s))"
    )
    return EXIT_OK


def run(args: argparse.Namespace) -> int:
    src = Path(args.input)
    from ..formats.model_file import is_model_file

    if is_model_file(src):
        if not src.is_file():
            print(f"tessera convert: cannot read {src}: not a file", file=sys.stderr)
            return EXIT_USAGE
        return _convert_model(args, src)
    try:
        data = loads_json(src.read_bytes())
    except OSError as e:
        print(f"tessera convert: cannot read {src}: {e.strerror or e}", file=sys.stderr)
        return EXIT_USAGE
    except SceneError as e:
        return scene_errors("convert", "cannot convert", str(src), e.errors, count=True)
    if not is_cs1230(data):
        print(
            f"tessera convert: {src} is not a CS1230 scenefile (no globalData or cameraData); "
            "a Tessera scene needs no conversion",
            file=sys.stderr,
        )
        return EXIT_USAGE
    to_stdout = args.output == "-"
    out_dir = Path.cwd() if to_stdout else Path(args.output).resolve().parent
    inferred, why = (None, None) if args.stage is not None else infer_stage(src)
    stage = args.stage or inferred
    try:
        settings = parse_course_settings(args.course_settings, stage)
        implied = stage is not None or args.course_settings is not None
        scene = convert_cs1230(
            data,
            stage=stage,
            settings=settings if implied else None,
            width=args.width or DEFAULT_WIDTH,
            height=args.height or DEFAULT_HEIGHT,
            base_dir=src.resolve().parent,
            embed_textures=args.embed_textures,
            relative_to=out_dir,
        )
        parse_scene(scene)  # the importer checks everything; this is the contract with render
    except SceneError as e:
        return scene_errors("convert", "cannot convert", str(src), e.errors, count=True)
    if (status := _write_scene(scene, args.output)) is not None:
        return status
    n_obj = _count_shapes(scene["objects"])
    print(
        f"tessera convert: wrote {args.output} ({n_obj} shape{'s' if n_obj != 1 else ''}, "
        f"{len(scene['lights'])} light(s), {len(scene.get('textures', {}))} texture(s), "
        f"{settings.describe()}" + (f", inferred: {why}" if inferred is not None else "") + ")",
        file=sys.stderr if to_stdout else sys.stdout,
    )
    return EXIT_OK
