"""From request bytes to accepted work, as plain functions of (body, limits, texture
folder): they run in a thread for small bodies and in a worker process
(:mod:`tessera.api.workers`) for large ones, never on the event loop.

Where a body is prepared is decided on its parsed document, never on its raw bytes (a
key written with a JSON escape, ``"m\\u0065sh"``, is the key ``mesh``):

* on the event loop only a small render body (:func:`prepare_render_on_loop`) whose
  document names none of :data:`OFF_LOOP_WORDS`, the only parse the loop ever runs;
* in a worker process every body of ``limits.offload_bytes`` or more, and every body whose
  document names one of :data:`WORKER_WORDS` (:func:`prepare_here_or_in_worker`,
  which runs in a thread and parses there);
* in a thread the rest.

Bodies that are not UTF-8 (UTF-16 and UTF-32, which ``json.loads`` would detect and
decode) are refused before any of this (``guard.load_json``, 400 ``malformed_json``).

What comes back is picklable: :class:`~tessera.scene.prepared.PreparedScene` objects
(their models, decoded textures and loaded meshes, which the render then uses) and the
job envelope. From a worker process a model comes back only when it pickles.
"""

from __future__ import annotations

import hashlib
import json
import pickle
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from ..errors import FieldError, LimitError, SceneError
from ..imageio import parse_format
from ..jobs.pending import weight
from ..scene.animation import MAX_FRAME_NUMBER, FrameLimitError, parse_frames
from ..scene.parse import errors_from_validation
from ..scene.prepared import PreparedScene
from ..settings import Limits
from . import guard
from .errors import BadFormat
from .scenes import accept_scene
from .schemas import JobRequest

REQUEST_PREPARED_BYTES = 64 << 20
"""Most bytes of validated models and decoded assets one request keeps for its render
(above one scene's texture budget, ``limits.max_scene_texture_bytes``, 48 MiB by
default): a batch of a thousand textured scenes does not hold a thousand decoded scenes,
and what a worker process sends back stays small beside its memory limit. A scene past
it keeps its identity alone (its job prepares it again) or, for a synchronous render,
its model without its assets (the engine loads them)."""


WORKER_WORDS = frozenset({"globalData", "cameraData", "mesh"})
"""Keys or string values that send a body of any size to a worker process: a CS1230
scenefile (a 1 KB template can expand to thousands of objects) and meshes (a short file
name can be a million-triangle file, whose reading would hold the interpreter lock)."""

OFF_LOOP_WORDS = WORKER_WORDS | {"textures"}
"""Keys or string values that keep a small render body off the event loop (a texture
names a file to decode, or carries one)."""


def mentions(data: Any, words: frozenset[str]) -> bool:
    """Whether a key or a string value anywhere in the parsed document ``data`` is one of
    ``words`` (an explicit stack: no recursion, whatever the nesting)."""
    stack = [data]
    while stack:
        v = stack.pop()
        if isinstance(v, dict):
            for k, x in v.items():
                if k in words:
                    return True
                if isinstance(x, dict | list):
                    stack.append(x)
                elif isinstance(x, str) and x in words:
                    return True
        elif isinstance(v, list):
            for x in v:
                if isinstance(x, dict | list):
                    stack.append(x)
                elif isinstance(x, str) and x in words:
                    return True
    return False


def prepare_render_on_loop(
    body: bytes, limits: Limits, texture_dir: Path | None
) -> PreparedScene | None:
    """A small ``POST /v1/render`` body accepted where it is called (the event loop), or
    None when its document names one of :data:`OFF_LOOP_WORDS` (the caller prepares it
    off the loop). Errors of the body itself are raised here."""
    data = guard.load_json(body, limits.max_json_depth)
    if mentions(data, OFF_LOOP_WORDS):
        return None
    return accept_scene(data, limits, texture_dir)


def prepare_here_or_in_worker(
    fn: Callable[[bytes, Limits, Path | None], Any],
    body: bytes,
    limits: Limits,
    texture_dir: Path | None,
    in_worker: Callable[..., Any],
) -> Any:
    """``fn(body, limits, texture_dir)`` in this thread, or through ``in_worker`` (a
    worker process: ``Workers.call``) with its :data:`REMOTE` twin when the parsed body
    names one of :data:`WORKER_WORDS`. A body that does not parse is refused here."""
    data = guard.load_json(body, limits.max_json_depth)
    if mentions(data, WORKER_WORDS):
        return in_worker(REMOTE.get(fn, fn), body, limits, texture_dir)
    return fn(body, limits, texture_dir)


def prepare_render(body: bytes, limits: Limits, texture_dir: Path | None) -> PreparedScene:
    """``POST /v1/render``: the body as an accepted scene (model kept)."""
    data = guard.load_json(body, limits.max_json_depth)
    return accept_scene(data, limits, texture_dir)


def _travelling(prepared: PreparedScene) -> PreparedScene:
    """``prepared`` as it can leave a worker process: its model comes back when it pickles
    (unpickling runs Python code, which lets the event loop in; validating again here
    would hold the interpreter lock in pydantic-core for the whole scene); a model that
    does not pickle (it may cache closures) stays there and its canonical JSON comes. Its
    decoded assets come when they fit :data:`REQUEST_PREPARED_BYTES`."""
    if prepared.asset_bytes() > REQUEST_PREPARED_BYTES:
        prepared = replace(prepared, textures=None, meshes=None)
    try:
        pickle.dumps(prepared.scene, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:  # noqa: BLE001 - any reason it cannot travel
        return replace(prepared, scene=None)
    return prepared


def prepare_render_remote(body: bytes, limits: Limits, texture_dir: Path | None) -> PreparedScene:
    """:func:`prepare_render` in a worker process."""
    return _travelling(prepare_render(body, limits, texture_dir))


@dataclass(frozen=True)
class PreparedJobs:
    """``POST /v1/jobs``: the envelope's options and the accepted scenes."""

    priority: int
    name: str | None
    client_token: str | None
    format: str
    scenes: list[PreparedScene]
    request_hash: str
    # per scene: what its job waits for, (the request's path, a job id or a batch index)
    after: tuple[tuple[tuple[str, str | int], ...], ...] = ()
    after_any_outcome: bool = False
    notify: dict | None = None  # {"url": ..., "events": [...]}, checked by the route
    frames: dict | None = None  # a sequence job: {"spec", "list", "chunk"} (NewJob.frames)


def _dependencies(
    after: list[str] | dict[str, list[str | int]] | None, n: int, limits: Limits
) -> tuple[tuple[tuple[str, str | int], ...], ...]:
    """Each of the ``n`` jobs' dependencies from the request's ``after``: a list for every
    job, or an object from a scene's index to its list (integers: other scenes of the
    batch). Refuses (422 naming the field) indexes out of range, too many entries and
    cycles among the batch's scenes."""
    if after is None:
        return ((),) * n
    if isinstance(after, list):
        own: dict[int, list[tuple[str, str | int]]] = {
            i: [(f"after[{k}]", ref) for k, ref in enumerate(after)] for i in range(n)
        }
        if len(after) > limits.max_after:
            _too_many("after", len(after), limits)
    else:
        own = {i: [] for i in range(n)}
        for key, refs in after.items():
            if not key.isdigit() or int(key) >= n:
                raise SceneError(
                    [FieldError(f"after.{key}", f"expected the index of a scene (0..{n - 1})")]
                )
            if len(refs) > limits.max_after:
                _too_many(f"after.{key}", len(refs), limits)
            for k, ref in enumerate(refs):
                path = f"after.{key}[{k}]"
                if isinstance(ref, int) and not 0 <= ref < n:
                    raise SceneError(
                        [FieldError(path, f"{ref} is not the index of a scene (0..{n - 1})")]
                    )
                own[int(key)].append((path, ref))
    _refuse_cycles(own)
    return tuple(tuple(own[i]) for i in range(n))


def _too_many(path: str, count: int, limits: Limits) -> None:
    raise LimitError(
        [
            FieldError(
                path,
                f"{count} jobs to wait for is above this server's limit of {limits.max_after}",
            )
        ]
    )


def _refuse_cycles(own: dict[int, list[tuple[str, str | int]]]) -> None:
    """A batch whose scenes wait for each other in a circle would wait for ever: 422."""
    edges = {i: [r for _, r in refs if isinstance(r, int)] for i, refs in own.items()}
    state: dict[int, int] = {}  # 1: on the current path, 2: done
    for start in edges:
        if state.get(start):
            continue
        path = [start]
        stack = [iter(edges[start])]
        state[start] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                stack.pop()
                continue
            if state.get(nxt) == 1:
                loop = path[path.index(nxt) :] + [nxt]
                names = " -> ".join(f"scenes[{i}]" for i in loop)
                raise SceneError(
                    [FieldError(f"after.{loop[0]}", f"a cycle: {names} (each waits for the next)")]
                )
            if not state.get(nxt):
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(edges[nxt]))


DEFAULT_CHUNK = 8
"""Frames per task of a sequence job submitted without ``chunk``: a fixed default (not
the cost model: estimating a scene's frame time takes probe renders, which a submit does
not run). A task reads the scene's assets once and overlaps each frame's host compile with
the render before it; it is what a device error retries."""


def _sequence(req: JobRequest, scenes: list[PreparedScene]) -> dict | None:
    """``frames`` / ``chunk`` of the request checked (422 naming the field and the rule):
    the sequence's ``{"spec", "list", "chunk"}``, or None for a job of single images."""
    if req.frames is None and req.chunk is None:
        return None
    if req.frames is None:
        raise SceneError([FieldError("chunk", "chunk (frames per task) goes with frames")])
    if req.scene is None:
        raise SceneError(
            [FieldError("frames", "frames go with scene (one animated scene), not scenes")]
        )
    if scenes[0].model().animation is None:
        raise SceneError([FieldError("frames", "the scene has no animation block")])
    try:
        frames = parse_frames(req.frames)
    except FrameLimitError as e:
        raise LimitError([FieldError("frames", str(e))]) from None
    except ValueError as e:
        raise SceneError([FieldError("frames", str(e))]) from None
    big = [f for f in frames if f > MAX_FRAME_NUMBER]
    if big:
        raise SceneError(
            [
                FieldError(
                    "frames", f"frame {big[0]} is above the last frame number {MAX_FRAME_NUMBER}"
                )
            ]
        )
    return {"spec": req.frames, "list": frames, "chunk": req.chunk or DEFAULT_CHUNK}


def prepare_jobs(body: bytes, limits: Limits, texture_dir: Path | None) -> PreparedJobs:
    """Validate the envelope and every scene (paths prefixed ``scene`` / ``scenes[i]``)."""
    data = guard.load_json(body, limits.max_json_depth)
    guard.check_tree(data, limits)
    if not isinstance(data, dict):
        raise SceneError([FieldError("", "the body must be a JSON object with scene or scenes")])
    scenes_raw = data.get("scenes")
    if isinstance(scenes_raw, list) and len(scenes_raw) > limits.max_batch:
        raise LimitError(
            [
                FieldError(
                    "scenes",
                    f"{len(scenes_raw)} scenes is above this server's batch limit "
                    f"of {limits.max_batch}",
                )
            ]
        )
    try:
        # strict: "priority": "5" or true is not an integer, as in scenes
        req = JobRequest.model_validate(data, strict=True)
    except ValidationError as e:
        errors = [FieldError(err.path or "scene", err.message) for err in errors_from_validation(e)]
        raise SceneError(errors) from None
    try:
        fmt = parse_format(req.format)
    except ValueError as e:
        raise BadFormat(str(e)) from None
    if req.scene is not None:
        scenes = [accept_scene(req.scene, limits, texture_dir, "scene", tree_checked=True)]
    else:
        assert req.scenes is not None
        scenes, errors = [], []
        kept = 0  # bytes of the models and decoded assets held for the batch
        for i, sc in enumerate(req.scenes):
            try:
                prepared = accept_scene(sc, limits, texture_dir, f"scenes[{i}]", tree_checked=True)
            except SceneError as e:
                errors.extend(e.errors)
                continue
            # A batch holds REQUEST_PREPARED_BYTES, not one decoded scene per entry: past
            # it a scene keeps its identity alone and is prepared again when its job runs.
            w = weight(prepared)
            if kept + w > REQUEST_PREPARED_BYTES:
                prepared = prepared.bare()
            else:
                kept += w
            scenes.append(prepared)
        if errors:
            raise SceneError(errors)
    frames = _sequence(req, scenes)
    after = _dependencies(req.after, len(scenes), limits)
    identity: list[Any] = [[s.digest for s in scenes], fmt, req.priority, req.name]
    if frames is not None:  # a request without frames hashes as it always did
        identity += [frames["spec"], frames["chunk"]]
    if req.after is not None:  # a request without dependencies hashes as it always did
        identity += [req.after, req.after_any_outcome]
    notify = req.notify.model_dump() if req.notify is not None else None
    if notify is not None:
        identity += [notify]
    request_hash = hashlib.sha256(json.dumps(identity, separators=(",", ":")).encode()).hexdigest()
    return PreparedJobs(
        req.priority,
        req.name,
        req.client_token,
        fmt,
        scenes,
        request_hash,
        after,
        req.after_any_outcome,
        notify,
        frames,
    )


def prepare_jobs_remote(body: bytes, limits: Limits, texture_dir: Path | None) -> PreparedJobs:
    """:func:`prepare_jobs` in a worker process."""
    prepared = prepare_jobs(body, limits, texture_dir)
    return replace(prepared, scenes=[_travelling(s) for s in prepared.scenes])


REMOTE = {prepare_render: prepare_render_remote, prepare_jobs: prepare_jobs_remote}
"""What runs in a worker process in place of a function (its result must pickle)."""
