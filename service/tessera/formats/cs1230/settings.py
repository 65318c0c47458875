"""The course's render settings: one typed object, the stage presets as named bundles.

The course's own ray tracer is driven by switches (shadows, reflection, refraction,
texture mapping and its filter, super-sampling with a sample count, depth of field); its
reference images were made with different switches per folder
(``../shared/conformance/cs1230/README.md``).  :class:`CourseSettings` holds them; the
presets :data:`PRESETS` are the stages (``intersect``, ``illuminate``); the public
contract on top of a stage is ``KEY=VALUE[,KEY=VALUE...]`` (:func:`parse_course_settings`,
``--course-settings`` on ``tessera render`` / ``tessera convert``, and the same keys as a
``course_settings`` object in API requests (:func:`settings_from_mapping`)).

Keys (:data:`KEYS`):

==================  ===========================================  ======================
key                 values                                        Tessera
==================  ===========================================  ======================
shadows             on, off                                       ``image.shadows``
reflection          on, off                                       off: every reflective 0
refraction          on, off                                       off: every transparent 0
textures            on, off                                       off: textures dropped
texture-filter      nearest, bilinear, bilinear-corner            each texture's filter
transmission        spec, course                                  ``image.transmission``
samples             1 .. 256                                      ``image.samples`` (any
                                                                  count: stratified)
depth-of-field      on, off                                       on: ``aperture`` and
                                                                  ``focalLength`` become
                                                                  the thin lens
max-depth           0 .. 16                                       ``image.max_depth``
==================  ===========================================  ======================
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from ...errors import FieldError, SceneError

StageName = Literal["intersect", "illuminate"]
Filter = Literal["nearest", "bilinear", "bilinear-corner"]
Transmission = Literal["spec", "course"]


class CourseSettings(BaseModel):
    """The switches of the course's ray tracer for one render (a stage preset, changed)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    stage: StageName = Field(description="the preset these settings started from")
    lights: tuple[str, ...] = Field(description="light types the stage's ray tracer rendered")
    shadows: bool
    reflection: bool
    refraction: bool
    textures: bool
    texture_filter: Filter = "nearest"
    transmission: Transmission = "course"
    samples: int = Field(1, ge=1, le=256)
    depth_of_field: bool = False
    max_depth: int = Field(4, ge=0, le=16)
    clamp_bounces: bool = True

    def changed(self) -> dict[str, str]:
        """The public keys whose value differs from the stage's preset, as KEY: VALUE."""
        base = PRESETS[self.stage]
        return {k: v for k, v in self.public().items() if v != base.public()[k]}

    def public(self) -> dict[str, str]:
        """Every public key with its value as written on the command line."""
        out = {}
        for key, (attr, _) in KEYS.items():
            v = getattr(self, attr)
            out[key] = ("on" if v else "off") if isinstance(v, bool) else str(v)
        return out

    def describe(self) -> str:
        """``stage intersect (inferred ...)`` style one-liner: the stage and the changes."""
        ch = self.changed()
        return f"stage {self.stage}" + (
            " with " + ",".join(f"{k}={v}" for k, v in ch.items()) if ch else ""
        )

    def metadata(self) -> dict[str, Any]:
        """What the output's metadata records: the stage and every key."""
        return {"stage": self.stage, **self.public()}


#: The stage presets: how each stage's ray tracer rendered (README of the conformance
#: data). ``transmission`` "course" is the course's rule (it only matters where an object
#: is transparent; none of the required scenes are).
PRESETS: dict[str, CourseSettings] = {
    "intersect": CourseSettings(
        stage="intersect",
        lights=("directional",),
        shadows=False,
        reflection=False,
        refraction=False,
        textures=False,
        max_depth=0,
    ),
    "illuminate": CourseSettings(
        stage="illuminate",
        lights=("directional", "point", "spot"),
        shadows=True,
        reflection=True,
        refraction=True,
        textures=True,
        max_depth=4,
    ),
}
DEFAULT_STAGE: StageName = "illuminate"

_ONOFF = ("on", "off")
#: public key -> (attribute, allowed values; None: an integer range)
KEYS: dict[str, tuple[str, tuple[str, ...] | tuple[int, int]]] = {
    "shadows": ("shadows", _ONOFF),
    "reflection": ("reflection", _ONOFF),
    "refraction": ("refraction", _ONOFF),
    "textures": ("textures", _ONOFF),
    "texture-filter": ("texture_filter", ("nearest", "bilinear", "bilinear-corner")),
    "transmission": ("transmission", ("spec", "course")),
    "samples": ("samples", (1, 256)),
    "depth-of-field": ("depth_of_field", _ONOFF),
    "max-depth": ("max_depth", (0, 16)),
}


def _allowed(spec: tuple) -> str:
    if isinstance(spec[0], int):
        return f"an integer from {spec[0]} to {spec[1]}"
    return "|".join(spec)


def valid_keys() -> str:
    """``shadows=on|off, ...``: every key with its values (for error messages and --help)."""
    return ", ".join(f"{k}={_allowed(spec)}" for k, (_, spec) in KEYS.items())


class CourseSettingsError(SceneError):
    """A bad ``--course-settings`` / ``course_settings`` entry (names the valid ones)."""


def _value(key: str, raw: Any, where: str) -> Any:
    """The attribute value of one public key (raises CourseSettingsError)."""
    attr, spec = KEYS[key]
    if isinstance(spec[0], int):
        if isinstance(raw, bool) or not (
            isinstance(raw, int) or (isinstance(raw, str) and raw.strip().isdigit())
        ):
            raise CourseSettingsError(
                [FieldError(where, f"{key} must be {_allowed(spec)}, got {raw!r}")]
            )
        n = int(raw)
        if not spec[0] <= n <= spec[1]:
            raise CourseSettingsError(
                [FieldError(where, f"{key} must be {_allowed(spec)}, got {n}")]
            )
        return n
    if spec is _ONOFF and isinstance(raw, bool):
        return raw
    text = raw.strip().lower() if isinstance(raw, str) else raw
    if text not in spec:
        raise CourseSettingsError(
            [FieldError(where, f"{key} must be one of {_allowed(spec)}, got {raw!r}")]
        )
    return text == "on" if spec is _ONOFF else text


def _key(raw: str, where: str) -> str:
    key = raw.strip().lower().replace("_", "-")
    if key not in KEYS:
        raise CourseSettingsError(
            [FieldError(where, f"unknown course setting {raw!r}; valid: {valid_keys()}")]
        )
    return key


def preset(stage: str | None) -> CourseSettings:
    """The preset of ``stage`` (default illuminate)."""
    name = stage or DEFAULT_STAGE
    if name not in PRESETS:
        raise CourseSettingsError(
            [FieldError("stage", f"unknown stage {name!r} (valid: {', '.join(PRESETS)})")]
        )
    return PRESETS[name]


def apply(base: CourseSettings, changes: dict[str, Any]) -> CourseSettings:
    """``base`` with public keys changed (values already checked)."""
    return base.model_copy(update={KEYS[k][0]: v for k, v in changes.items()})


def parse_course_settings(text: str | None, stage: str | None = None) -> CourseSettings:
    """``KEY=VALUE[,KEY=VALUE...]`` on top of ``stage``'s preset (CourseSettingsError on an
    unknown key or value, naming every valid one)."""
    base = preset(stage)
    if not text:
        return base
    changes: dict[str, Any] = {}
    for item in text.split(","):
        if not item.strip():
            continue
        k, eq, v = item.partition("=")
        if not eq:
            raise CourseSettingsError(
                [
                    FieldError(
                        "course-settings",
                        f"expected KEY=VALUE, got {item.strip()!r}; valid: {valid_keys()}",
                    )
                ]
            )
        key = _key(k, "course-settings")
        changes[key] = _value(key, v, f"course-settings.{key}")
    return apply(base, changes)


def settings_from_mapping(
    data: Any, stage: str | None = None, where: str = "course_settings"
) -> CourseSettings:
    """The API's ``course_settings`` object: the same keys (``texture-filter`` or
    ``texture_filter``), values as on the command line (``"on"``/``"off"`` or booleans,
    integers for samples and max-depth); a ``stage`` key picks the preset."""
    if data is None:
        return preset(stage)
    if not isinstance(data, dict):
        raise CourseSettingsError([FieldError(where, "must be an object of KEY: VALUE")])
    data = dict(data)
    if "stage" in data:
        stage = data.pop("stage")
        if not isinstance(stage, str):
            raise CourseSettingsError(
                [FieldError(f"{where}.stage", "must be intersect or illuminate")]
            )
    base = preset(stage)
    changes: dict[str, Any] = {}
    for k, v in data.items():
        key = _key(str(k), f"{where}.{k}")
        changes[key] = _value(key, v, f"{where}.{k}")
    return apply(base, changes)


def infer_stage(scene_file: str | Path | None) -> tuple[StageName | None, str | None]:
    """The stage a scene file's location names, where it is unambiguous: one of its
    folders is ``intersect`` or ``illuminate`` (and not both). Returns (stage, why)."""
    if scene_file is None:
        return None, None
    parts = [p.lower() for p in Path(scene_file).resolve().parent.parts]
    found = {p for p in parts if p in PRESETS}
    if len(found) != 1:
        return None, None
    (stage,) = found
    return stage, f"the scene is under an {stage}/ folder"  # type: ignore[return-value]
