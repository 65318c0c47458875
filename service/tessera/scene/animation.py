"""Animation: keyframed tracks on the camera, named lights and named objects, and the
scene they give at a frame.

A scene's ``animation`` block (docs/scene-format.md, "Animation") holds ``fps``, a frame
range and ``tracks``. A track animates one property of one target:

* ``"camera"``: any camera field (``eye``, ``look_at``, ``up``, ``fov_y``, ``aperture``,
  ``focal_distance``);
* ``"light:NAME"``: any field of that light's kind but ``type`` and ``name``;
* ``"object:NAME"``: ``translate``, ``rotate`` or ``scale`` of that object or group, an
  extra placement applied after its own ``transform`` (in its parent's space), as
  ``T(t) R(t) S(t)``, glTF's node order.

Values between keys, with f the frame and keys at frames f_0 < f_1 < ...:

* ``step``: the value of the last key at or before f;
* ``linear``: (1 - s) p_k + s p_k+1 with s = (f - f_k) / (f_k+1 - f_k); rotations by slerp
  on the shorter arc (the later quaternion's sign flipped where the dot product is
  negative, so two keys more than 180 degrees apart turn the short way);
* ``smooth``: the cubic Hermite spline through the keys with Catmull-Rom tangents
  m_k = (p_k+1 - p_k-1) / (f_k+1 - f_k-1) (one-sided at the first and last key); rotations
  by Shoemake's squad with the same neighbours.

Before the first key and after the last the end value holds. A frame's scene is validated
as any scene is (a smooth track may overshoot a bound between its keys: the error names
the frame).

Frame lists (``parse_frames``): ``"1-240"``, ``"1-240x2"`` (every second), ``"1,5,10-20"``,
at most ``MAX_FRAMES`` frames per request.
"""

from __future__ import annotations

import builtins
import math
from typing import Any, Literal, Union

import numpy as np
from pydantic import Field, ValidationError, model_validator

from ..errors import FieldError, SceneError
from .model_base import Rotate, TransformOp, Vec3, _Strict, check_invertible, compose

Scene = Any  # scene/model.Scene (which imports this module)

MAX_FRAMES = 10_000  # frames one request may render (a sequence job, tessera render --frames)
MAX_FRAME_NUMBER = 10_000_000
MAX_TRACKS = 10_000
MAX_KEYS = 100_000  # keys in all the tracks of one scene
OBJECT_PROPERTIES = ("translate", "rotate", "scale")
CAMERA_PROPERTIES = ("eye", "look_at", "up", "fov_y", "aperture", "focal_distance")


class Quaternion(_Strict):
    """A rotation as a unit quaternion (x, y, z, w); normalised when read."""

    quaternion: tuple[float, float, float, float]

    @model_validator(mode="after")
    def _nonzero(self) -> Quaternion:
        if not any(self.quaternion):
            raise ValueError("quaternion must be non-zero")
        return self


KeyValue = Union[float, Vec3, Rotate, Quaternion]  # noqa: UP007


class Key(_Strict):
    frame: float = Field(ge=-MAX_FRAME_NUMBER, le=MAX_FRAME_NUMBER, description="frame number")
    value: KeyValue = Field(
        description="a number, a 3-vector, or for rotate {axis, angle} or {quaternion: [x, y, z, w]}"
    )


class Track(_Strict):
    """Keyframes of one property of one target."""

    target: str = Field(
        description="'camera', 'light:NAME' or 'object:NAME' (an object's or group's name)"
    )
    property: str = Field(
        description="a camera or light field; for objects translate, rotate or scale"
    )
    interpolation: Literal["step", "linear", "smooth"] = "linear"
    keys: list[Key] = Field(min_length=1, max_length=MAX_KEYS)

    @model_validator(mode="after")
    def _increasing(self) -> Track:
        frames = [k.frame for k in self.keys]
        for i in range(1, len(frames)):
            if frames[i] <= frames[i - 1]:
                raise ValueError(
                    f"keys[{i}].frame: key frames must increase ({frames[i]:g} after "
                    f"{frames[i - 1]:g})"
                )
        return self

    @builtins.property
    def kind(self) -> str:
        """'object', 'camera' or 'light'."""
        return self.target.split(":", 1)[0]

    @builtins.property
    def name(self) -> str | None:
        return self.target.split(":", 1)[1] if ":" in self.target else None


class Animation(_Strict):
    """Tessera extension: keyframed tracks (docs/scene-format.md, "Animation")."""

    fps: float = Field(24.0, gt=0, le=1000, description="frames per second (metadata, timing)")
    frame_start: int = Field(1, ge=0, le=MAX_FRAME_NUMBER, description="first frame")
    frame_end: int | None = Field(
        None,
        ge=0,
        le=MAX_FRAME_NUMBER,
        description="last frame, inclusive; default the last key's frame (at least frame_start)",
    )
    tracks: list[Track] = Field(default_factory=list, max_length=MAX_TRACKS)

    @model_validator(mode="after")
    def _check(self) -> Animation:
        if self.frame_end is not None and self.frame_end < self.frame_start:
            raise ValueError(
                f"frame_end ({self.frame_end}) must be at least frame_start ({self.frame_start})"
            )
        if sum(len(t.keys) for t in self.tracks) > MAX_KEYS:
            raise ValueError(f"at most {MAX_KEYS} keys in all the tracks together")
        return self

    @property
    def last_frame(self) -> int:
        if self.frame_end is not None:
            return self.frame_end
        last = max((t.keys[-1].frame for t in self.tracks), default=self.frame_start)
        return max(self.frame_start, math.ceil(last))

    def frames(self) -> list[int]:
        """Every frame of the range."""
        return list(range(self.frame_start, self.last_frame + 1))


# --------------------------------------------------------------------------- frames


class FrameLimitError(ValueError):
    """A frame list with more frames than the limit (a ValueError, as every bad list is)."""


def parse_frames(spec: str, limit: int = MAX_FRAMES) -> list[int]:
    """``"1-48"``, ``"1-240x2"``, ``"1,5,10-20"`` -> the frames, in the order given, each
    once; ValueError naming the part that is wrong (:class:`FrameLimitError` when there
    are more than ``limit``)."""
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError("a frame list is like 1-48, 1-240x2 or 1,5,10-20 (got nothing)")
    frames: list[int] = []
    seen: set[int] = set()
    for part in spec.split(","):
        p = part.strip()
        step = 1
        if "x" in p:
            p, _, s = p.partition("x")
            if not s.strip().isdigit() or int(s) < 1:
                raise ValueError(f"frame list part {part.strip()!r}: the step after x must be >= 1")
            step = int(s)
        lo, dash, hi = p.strip().partition("-")
        lo, hi = lo.strip(), hi.strip()
        if not lo.isdigit() or (dash and not hi.isdigit()):
            raise ValueError(
                f"frame list part {part.strip()!r} is not N, N-M or N-MxS (whole frames >= 0)"
            )
        a, b = int(lo), int(hi) if dash else int(lo)
        if b < a:
            raise ValueError(f"frame list part {part.strip()!r}: the range ends before it starts")
        if step != 1 and not dash:
            raise ValueError(f"frame list part {part.strip()!r}: a step needs a range (N-MxS)")
        count = (b - a) // step + 1
        if len(frames) + count > limit:
            raise FrameLimitError(f"frame list {spec!r} has more than {limit} frames (the limit)")
        for f in range(a, b + 1, step):
            if f not in seen:
                seen.add(f)
                frames.append(f)
    return frames


# --------------------------------------------------------------------------- interpolation


def _bracket(frames: np.ndarray, f: float) -> tuple[int, float]:
    """(k, s): f lies between keys k and k+1 at fraction s (ends clamped: s = 0 or 1)."""
    n = len(frames)
    if n == 1 or f <= frames[0]:
        return 0, 0.0
    if f >= frames[-1]:
        return n - 2, 1.0
    k = int(np.searchsorted(frames, f, side="right")) - 1
    return k, float((f - frames[k]) / (frames[k + 1] - frames[k]))


def interpolate_vector(frames, values, f: float, mode: str) -> np.ndarray:
    """The value at frame ``f`` of keys ``values`` (n, d) at ``frames`` (n,)."""
    fr = np.asarray(frames, dtype=np.float64)
    p = np.asarray(values, dtype=np.float64).reshape(len(fr), -1)
    if len(fr) == 1:
        return p[0].copy()
    if mode == "step":
        if f < fr[0]:
            return p[0].copy()
        return p[int(np.searchsorted(fr, f, side="right")) - 1].copy()
    k, s = _bracket(fr, f)
    if mode == "linear" or s in (0.0, 1.0):
        return (1.0 - s) * p[k] + s * p[k + 1]
    h = fr[k + 1] - fr[k]

    def tangent(i: int) -> np.ndarray:
        if i == 0:
            return (p[1] - p[0]) / (fr[1] - fr[0])
        if i == len(fr) - 1:
            return (p[i] - p[i - 1]) / (fr[i] - fr[i - 1])
        return (p[i + 1] - p[i - 1]) / (fr[i + 1] - fr[i - 1])

    s2, s3 = s * s, s * s * s
    h00, h10 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s
    h01, h11 = -2 * s3 + 3 * s2, s3 - s2
    return h00 * p[k] + h10 * h * tangent(k) + h01 * p[k + 1] + h11 * h * tangent(k + 1)


def quat_from_value(v: Rotate | Quaternion) -> np.ndarray:
    """(x, y, z, w), unit length."""
    if isinstance(v, Quaternion):
        q = np.asarray(v.quaternion, dtype=np.float64)
        return q / np.linalg.norm(q)
    a = np.asarray(v.axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    half = math.radians(v.angle) / 2.0
    return np.array([*(a * math.sin(half)), math.cos(half)])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def _quat_conj(q: np.ndarray) -> np.ndarray:
    return np.array([-q[0], -q[1], -q[2], q[3]])


def _quat_log(q: np.ndarray) -> np.ndarray:
    """log of a unit quaternion: (axis * angle/2, 0)."""
    v = q[:3]
    s = np.linalg.norm(v)
    if s < 1e-15:
        return np.zeros(4)
    theta = math.atan2(s, q[3])
    return np.array([*(v / s * theta), 0.0])


def _quat_exp(q: np.ndarray) -> np.ndarray:
    v = q[:3]
    theta = np.linalg.norm(v)
    if theta < 1e-15:
        return np.array([0.0, 0.0, 0.0, 1.0])
    return np.array([*(v / theta * math.sin(theta)), math.cos(theta)])


def slerp(a: np.ndarray, b: np.ndarray, s: float, shortest: bool = True) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions (on the shorter arc by default)."""
    d = float(np.dot(a, b))
    if shortest and d < 0.0:
        b, d = -b, -d
    d = min(1.0, max(-1.0, d))
    if d > 1.0 - 1e-12:  # nearly equal: the chord is the arc
        q = (1.0 - s) * a + s * b
        return q / np.linalg.norm(q)
    theta = math.acos(d)
    st = math.sin(theta)
    return (math.sin((1.0 - s) * theta) / st) * a + (math.sin(s * theta) / st) * b


def _aligned(qs: list[np.ndarray]) -> list[np.ndarray]:
    """Each key's sign chosen so that consecutive keys are on the shorter arc."""
    out = [qs[0]]
    for q in qs[1:]:
        out.append(-q if float(np.dot(out[-1], q)) < 0.0 else q)
    return out


def interpolate_rotation(frames, quats: list[np.ndarray], f: float, mode: str) -> np.ndarray:
    """The unit quaternion at frame ``f``."""
    fr = np.asarray(frames, dtype=np.float64)
    if len(fr) == 1:
        return quats[0]
    if mode == "step":
        if f < fr[0]:
            return quats[0]
        return quats[int(np.searchsorted(fr, f, side="right")) - 1]
    q = _aligned(quats)
    k, s = _bracket(fr, f)
    if mode == "linear" or s in (0.0, 1.0):
        return slerp(q[k], q[k + 1], s)

    def inner(i: int) -> np.ndarray:  # Shoemake's quadrangle point
        if i == 0 or i == len(q) - 1:
            return q[i]
        inv = _quat_conj(q[i])
        t = -(_quat_log(quat_mul(inv, q[i + 1])) + _quat_log(quat_mul(inv, q[i - 1]))) / 4.0
        return quat_mul(q[i], _quat_exp(t))

    a = slerp(q[k], q[k + 1], s, shortest=False)
    b = slerp(inner(k), inner(k + 1), s, shortest=False)
    r = slerp(a, b, 2.0 * s * (1.0 - s), shortest=False)
    return r / np.linalg.norm(r)


def quat_matrix(q: np.ndarray) -> np.ndarray:
    """The 4x4 rotation of a unit quaternion (x, y, z, w), acting on column vectors."""
    x, y, z, w = q
    m = np.eye(4)
    m[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    return m


# --------------------------------------------------------------------------- validation


def _value_kind(v: Any) -> str:
    if isinstance(v, Rotate | Quaternion):
        return "rotation"
    if isinstance(v, tuple):
        return "vec3"
    return "scalar"


def _field_kind(model: Any, prop: str) -> str | None:
    """'vec3' or 'scalar' for a camera or light field (from its current value)."""
    v = getattr(model, prop, None)
    if isinstance(v, tuple) and len(v) == 3:
        return "vec3"
    if isinstance(v, int | float) and not isinstance(v, bool):
        return "scalar"
    if v is None and prop == "focal_distance":
        return "scalar"
    return None


def named_objects(objects: list) -> dict[str, tuple[int, ...]]:
    """name -> index path (into objects, then children) of every named object or group."""
    out: dict[str, tuple[int, ...]] = {}
    stack = [((i,), o) for i, o in enumerate(objects)]
    while stack:
        path, o = stack.pop()
        name = getattr(o, "name", None)
        if name is not None:
            out.setdefault(name, path)
        for j, c in enumerate(getattr(o, "children", ()) or ()):
            stack.append(((*path, j), c))
    return out


def _object_path(path: tuple[int, ...]) -> str:
    return "objects" + "".join(
        f"[{i}]" if k == 0 else f".children[{i}]" for k, i in enumerate(path)
    )


def check_names(scene: Scene) -> list[str]:
    """Names are unique among lights and among objects (errors as 'path: message')."""
    errors: list[str] = []
    seen: dict[str, str] = {}
    for i, light in enumerate(scene.lights):
        if light.name is not None:
            if light.name in seen:
                errors.append(
                    f"lights[{i}].name: {light.name!r} is already the name of {seen[light.name]}"
                )
            seen.setdefault(light.name, f"lights[{i}]")
    seen = {}
    stack = [((i,), o) for i, o in reversed(list(enumerate(scene.objects)))]
    while stack:
        path, o = stack.pop()
        name = getattr(o, "name", None)
        if name is not None:
            where = _object_path(path)
            if name in seen:
                errors.append(f"{where}.name: {name!r} is already the name of {seen[name]}")
            seen.setdefault(name, where)
        children = getattr(o, "children", ()) or ()
        stack.extend(((*path, j), c) for j, c in reversed(list(enumerate(children))))
    return errors


def check_tracks(scene: Scene) -> list[str]:
    """Each track names a target that exists and a property it has, with values of the
    property's kind; one track per (target, property)."""
    import difflib

    anim = scene.animation
    if anim is None:
        return []
    errors: list[str] = []
    lights = {light.name: light for light in scene.lights if light.name is not None}
    objects = named_objects(scene.objects) if not scene.is_bulk else {}
    seen: set[tuple[str, str]] = set()
    for i, tr in enumerate(anim.tracks):
        p = f"animation.tracks[{i}]"
        kind, name = tr.kind, tr.name
        if kind == "camera" and name is None:
            props: tuple[str, ...] = CAMERA_PROPERTIES
            target_model: Any = scene.camera
        elif kind == "light" and name:
            if name not in lights:
                near = difflib.get_close_matches(name, list(lights), n=1)
                hint = f" (did you mean {near[0]!r}?)" if near else ""
                errors.append(f"{p}.target: no light is named {name!r}{hint}")
                continue
            target_model = lights[name]
            props = tuple(f for f in type(target_model).model_fields if f not in ("type", "name"))
        elif kind == "object" and name:
            if name not in objects:
                near = difflib.get_close_matches(name, list(objects), n=1)
                hint = f" (did you mean {near[0]!r}?)" if near else ""
                errors.append(f"{p}.target: no object or group is named {name!r}{hint}")
                continue
            target_model = None
            props = OBJECT_PROPERTIES
        else:
            errors.append(f"{p}.target: must be 'camera', 'light:NAME' or 'object:NAME'")
            continue
        if tr.property not in props:
            near = difflib.get_close_matches(tr.property, list(props), n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            errors.append(
                f"{p}.property: {tr.target} has no animatable property {tr.property!r}{hint}; "
                f"one of {', '.join(props)}"
            )
            continue
        if (tr.target, tr.property) in seen:
            errors.append(f"{p}: a second track for {tr.target} {tr.property}")
        seen.add((tr.target, tr.property))
        if target_model is not None:
            want = _field_kind(target_model, tr.property)
        else:
            want = {"translate": "vec3", "rotate": "rotation", "scale": "scale"}[tr.property]
        for j, key in enumerate(tr.keys):
            got = _value_kind(key.value)
            ok = got == want or (want == "scale" and got in ("vec3", "scalar"))
            if not ok:
                what = {
                    "vec3": "a 3-vector [x, y, z]",
                    "scalar": "a number",
                    "rotation": "{axis, angle} or {quaternion: [x, y, z, w]}",
                    "scale": "a number or a 3-vector",
                }[want]
                errors.append(f"{p}.keys[{j}].value: {tr.property} takes {what}")
            elif want == "scale":
                s = (key.value,) * 3 if got == "scalar" else key.value
                if any(c == 0 for c in s):
                    errors.append(f"{p}.keys[{j}].value: scale must have no zero factor")
    return errors


# --------------------------------------------------------------------------- a frame's scene


def _track_value(tr: Track, f: float):
    frames = [k.frame for k in tr.keys]
    if tr.property == "rotate":
        return interpolate_rotation(
            frames, [quat_from_value(k.value) for k in tr.keys], f, tr.interpolation
        )
    vals = []
    for k in tr.keys:
        v = k.value
        if tr.property == "scale" and not isinstance(v, tuple):
            v = (v, v, v)
        vals.append(v if isinstance(v, tuple) else (v,))
    out = interpolate_vector(frames, vals, f, tr.interpolation)
    return tuple(float(x) for x in out) if len(out) == 3 else float(out[0])


def _loc(loc: tuple) -> str:
    return "".join(f"[{x}]" if isinstance(x, int) else f".{x}" for x in loc)


def _frame_error(
    frame: float, where: str, e: ValidationError | ValueError, smooth: bool
) -> SceneError:
    hint = (
        " (a smooth track can overshoot between its keys: add a key or use linear)"
        if smooth
        else ""
    )
    if isinstance(e, ValidationError):
        errs = [
            FieldError(
                f"{where}{_loc(tuple(d['loc']))}",
                f"at animation frame {frame:g}: {d['msg']}{hint}",
            )
            for d in e.errors()
        ]
    else:
        errs = [FieldError(where, f"at animation frame {frame:g}: {e}{hint}")]
    return SceneError(errs)


def scene_at(scene: Scene, frame: float) -> Scene:
    """The static scene at ``frame`` (no ``animation`` block): tracks applied, what no
    track touches shared with ``scene`` (a scene whose objects do not move keeps its
    flattened primitives)."""
    anim = scene.animation
    if anim is None:
        return scene
    update: dict[str, Any] = {"animation": None}
    by_kind: dict[str, list[Track]] = {"camera": [], "light": [], "object": []}
    for tr in anim.tracks:
        by_kind[tr.kind].append(tr)

    if by_kind["camera"]:
        data = scene.camera.model_dump()
        smooth = False
        for tr in by_kind["camera"]:
            data[tr.property] = _track_value(tr, frame)
            smooth |= tr.interpolation == "smooth"
        try:
            update["camera"] = type(scene.camera).model_validate(data)
        except ValidationError as e:
            raise _frame_error(frame, "camera", e, smooth) from None

    if by_kind["light"]:
        lights = list(scene.lights)
        index = {light.name: i for i, light in enumerate(lights) if light.name is not None}
        changes: dict[int, dict] = {}
        smooth_at: dict[int, bool] = {}
        for tr in by_kind["light"]:
            i = index[tr.name]
            changes.setdefault(i, lights[i].model_dump())[tr.property] = _track_value(tr, frame)
            smooth_at[i] = smooth_at.get(i, False) or tr.interpolation == "smooth"
        for i, data in changes.items():
            try:
                lights[i] = type(lights[i]).model_validate(data)
            except ValidationError as e:
                raise _frame_error(frame, f"lights[{i}]", e, smooth_at[i]) from None
        update["lights"] = lights

    moved = False
    if by_kind["object"]:
        paths = named_objects(scene.objects)
        placements: dict[tuple[int, ...], dict[str, Any]] = {}
        for tr in by_kind["object"]:
            placements.setdefault(paths[tr.name], {})[tr.property] = (
                _track_value(tr, frame),
                tr.interpolation == "smooth",
            )
        objects = list(scene.objects)
        for path, props in placements.items():
            ops: list[TransformOp] = []
            smooth = any(s for _, s in props.values())
            if "scale" in props:
                ops.append(TransformOp(scale=props["scale"][0]))
            if "rotate" in props:
                ops.append(TransformOp(matrix=tuple(map(tuple, quat_matrix(props["rotate"][0])))))
            if "translate" in props:
                ops.append(TransformOp(translate=props["translate"][0]))
            where = _object_path(path) + ".transform"
            try:
                objects = _replace_at(objects, path, ops)
                node = _get_at(objects, path)
                check_invertible(compose(node.transform))
            except ValueError as e:
                raise _frame_error(frame, where, e, smooth) from None
        update["objects"] = objects
        moved = True

    out = scene.model_copy(update=update)
    if moved:
        out.__pydantic_private__ = {**(out.__pydantic_private__ or {}), "_flat": None}
    return out


def still(scene: Scene) -> Scene:
    """The scene a single render of ``scene`` shows: its first frame when it is animated."""
    if scene.animation is None:
        return scene
    return scene_at(scene, scene.animation.frame_start)


def _get_at(objects: list, path: tuple[int, ...]):
    node = objects[path[0]]
    for i in path[1:]:
        node = node.children[i]
    return node


def _replace_at(objects: list, path: tuple[int, ...], ops: list[TransformOp]) -> list:
    """A copy of ``objects`` where the object at ``path`` has ``ops`` appended to its
    transform (its ancestors copied, everything else shared)."""
    out = list(objects)
    i = path[0]
    node = out[i]
    if len(path) == 1:
        out[i] = node.model_copy(update={"transform": (*node.transform, *ops)})
    else:
        out[i] = node.model_copy(update={"children": _replace_at(node.children, path[1:], ops)})
    return out
