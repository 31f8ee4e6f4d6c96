"""Pipeline config: ``pipelines/*.toml`` -> frozen dataclasses (docs/design.md, "Pipeline config").

Every key has a default and the defaults auto-detect, so ``Pipeline()`` is the default pipeline.
A file is validated against ``schemas/pipeline.schema.json`` first (unknown keys are an error that
names the key), then each section's ``__post_init__`` checks what a schema cannot.
"""

from __future__ import annotations

import dataclasses
import json
import re
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sketchify.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

SCHEMA_DIR = Path(__file__).parent / "schemas"
GOAL_KINDS = ("line", "color", "sobel", "image")


def _fail(key: str, value: Any, why: str) -> None:
    raise ConfigError(f"{key} = {value!r}: {why}")


@dataclass(frozen=True)
class SourceConfig:
    image_topic: str | None = None  # None: the recording's only image topic
    time: str = "header"  # "header" (message stamp, log time when absent) | "log"
    max_pixels: int = 50_000_000  # larger images are refused (decompression bombs)
    strict: bool = False  # non-monotonic timestamps are an error instead of a warning
    # Several cameras: each listed topic (LeRobot: camera key) goes into the shards with its own
    # frames; ``goal_camera`` (a listed topic or its camera name; None: the first) makes the goal.
    image_topics: tuple[str, ...] | None = None
    goal_camera: str | None = None

    def __post_init__(self) -> None:
        if self.image_topics is not None:
            object.__setattr__(self, "image_topics", tuple(self.image_topics))
            _check_cameras(self)
        elif self.goal_camera is not None:
            _fail("source.goal_camera", self.goal_camera, "needs source.image_topics")
        if self.time not in ("header", "log"):
            _fail("source.time", self.time, 'must be "header" or "log"')
        if self.max_pixels <= 0:
            _fail("source.max_pixels", self.max_pixels, "must be positive")


def camera_name(topic: str) -> str:
    """A camera's name in shard member names (``obs.<camera>.NNNN.jpg``): the topic or camera key
    without LeRobot's ``observation.images.`` prefix, letters, digits, ``_`` and ``-`` only (a
    dot would end a WebDataset key's extension early, a slash would make a folder in the tar)."""
    bare = topic.removeprefix("observation.images.")
    return re.sub(r"[^A-Za-z0-9_-]+", "_", bare).strip("_") or "camera"


def _check_cameras(source: SourceConfig) -> None:
    topics = source.image_topics or ()
    if not topics:
        _fail("source.image_topics", list(topics), "needs at least one topic")
    if source.image_topic is not None:
        _fail("source.image_topic", source.image_topic, "give either image_topic or image_topics")
    names = [camera_name(t) for t in topics]
    for i, name in enumerate(names):
        if name in names[:i]:
            other = topics[names.index(name)]
            _fail("source.image_topics", list(topics), f"{other} and {topics[i]} both make camera name {name!r}")
    if source.goal_camera is not None and source.goal_camera not in (*topics, *names):
        _fail("source.goal_camera", source.goal_camera, f"not one of source.image_topics ({', '.join(topics)})")


@dataclass(frozen=True)
class ActionsConfig:
    topic: str | None = None  # None: a topic named like "action"
    field: str | None = None  # dotted path to a numeric array in any message
    derive_from: str | None = None  # actions = next minus current of this state topic
    joint_field: str = "position"  # JointState: "position" | "velocity"
    names: tuple[str, ...] | None = None  # None: from the message (layout labels, joint names)
    align: str = "nearest"  # "nearest" | "previous"
    max_skew_ms: float = 100.0
    state_topic: str | None = None  # optional state stream stored beside the actions

    def __post_init__(self) -> None:
        if self.align not in ("nearest", "previous"):
            _fail("actions.align", self.align, 'must be "nearest" or "previous"')
        if self.max_skew_ms < 0:
            _fail("actions.max_skew_ms", self.max_skew_ms, "must be >= 0")
        if self.joint_field not in ("position", "velocity"):
            _fail("actions.joint_field", self.joint_field, 'must be "position" or "velocity"')
        if self.topic is not None and self.derive_from is not None:
            _fail("actions.derive_from", self.derive_from, "give either topic or derive_from")
        if self.names is not None:
            object.__setattr__(self, "names", tuple(self.names))


@dataclass(frozen=True)
class LanguageConfig:
    topic: str | None = None  # None: a topic named like instruction / language / task
    text: str | None = None  # fixed instruction for every episode

    def __post_init__(self) -> None:
        if self.topic is not None and self.text is not None:
            _fail("language.text", self.text, "give either topic or text")


@dataclass(frozen=True)
class EpisodesConfig:
    split: str = "file"  # "file" | "gap" | "topic"
    gap_s: float = 2.0
    marker_topic: str | None = None
    min_frames: int = 2

    def __post_init__(self) -> None:
        if self.split not in ("file", "gap", "topic"):
            _fail("episodes.split", self.split, 'must be "file", "gap" or "topic"')
        if self.gap_s <= 0:
            _fail("episodes.gap_s", self.gap_s, "must be positive")
        if self.split == "topic" and not self.marker_topic:
            _fail("episodes.marker_topic", self.marker_topic, 'required when split = "topic"')
        if self.min_frames < 1:
            _fail("episodes.min_frames", self.min_frames, "must be >= 1")


@dataclass(frozen=True)
class GoalConfig:
    frame: int = -1  # the hindsight goal; -1 = the last frame
    mix: Mapping[str, float] = field(
        default_factory=lambda: {"line": 0.4, "color": 0.2, "sobel": 0.2, "image": 0.2}
    )
    # The square of the goal frame (x0, y0, side, fractions of it) that every goal is made from,
    # at ``size`` pixels (0: the square's own). With a fixed camera whose workspace is a part of
    # the frame, T then draws the objects at its own input size instead of a few pixels each; the
    # policy is told (shard meta goal.view) and cuts its crops of the goal from it. None: the frame.
    view: tuple[float, float, float] | None = None
    size: int = 0

    def __post_init__(self) -> None:
        if self.view is not None:
            view = tuple(float(v) for v in self.view)
            if len(view) != 3 or view[2] <= 0 or min(view) < 0 or max(view[0], view[1]) + view[2] > 1 + 1e-9:
                _fail("goal.view", self.view, "must be [x0, y0, side] of a square inside the frame")
            object.__setattr__(self, "view", view)
        if self.size < 0:
            _fail("goal.size", self.size, "must be >= 0")
        mix = dict(self.mix)
        for kind, p in mix.items():
            if kind not in GOAL_KINDS:
                _fail(f"goal.mix.{kind}", p, f"unknown goal kind (known: {', '.join(GOAL_KINDS)})")
            if p < 0:
                _fail(f"goal.mix.{kind}", p, "must be >= 0")
        if sum(mix.values()) <= 0:
            _fail("goal.mix", mix, "needs a positive weight")
        # Normalised, in the fixed order of GOAL_KINDS so the draw does not depend on key order.
        total = sum(mix.values())
        object.__setattr__(self, "mix", {k: mix[k] / total for k in GOAL_KINDS if k in mix})


@dataclass(frozen=True)
class AugmentConfig:
    """The paper's distortions of the goal; each applied with its probability."""

    affine_p: float = 0.5
    rotation_deg: float = 8.0
    scale: tuple[float, float] = (0.9, 1.1)
    shear_deg: float = 5.0
    translate: float = 0.05  # fraction of the image size
    perspective_p: float = 0.3
    perspective: float = 0.06  # max corner displacement, fraction of the image size
    stroke_p: float = 0.3
    stroke_px: tuple[int, int] = (-1, 2)  # erode (< 0) .. dilate (> 0), in pixels
    color_blur: float = 0.03  # blur sigma of the colourised sketch, fraction of the image size
    color_wash: float = 0.35  # colourised sketch: 0 = white paper between strokes, 1 = the blurred goal

    def __post_init__(self) -> None:
        for name in ("affine_p", "perspective_p", "stroke_p"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                _fail(f"augment.{name}", p, "must be a probability in [0, 1]")
        object.__setattr__(self, "scale", tuple(self.scale))
        object.__setattr__(self, "stroke_px", tuple(self.stroke_px))
        if self.scale[0] > self.scale[1] or self.scale[0] <= 0:
            _fail("augment.scale", self.scale, "must be [low, high] with 0 < low <= high")
        if self.stroke_px[0] > self.stroke_px[1]:
            _fail("augment.stroke_px", self.stroke_px, "must be [low, high]")
        for name in ("rotation_deg", "shear_deg", "translate", "perspective", "color_blur"):
            if getattr(self, name) < 0:
                _fail(f"augment.{name}", getattr(self, name), "must be >= 0")
        if not 0.0 <= self.color_wash <= 1.0:
            _fail("augment.color_wash", self.color_wash, "must be in [0, 1]")


@dataclass(frozen=True)
class OutputConfig:
    episodes_per_shard: int = 64
    raw_format: str = "jpeg"  # how raw (uncompressed) frames are encoded once: "jpeg" | "png"
    jpeg_quality: int = 95

    def __post_init__(self) -> None:
        if self.episodes_per_shard < 1:
            _fail("output.episodes_per_shard", self.episodes_per_shard, "must be >= 1")
        if self.raw_format not in ("jpeg", "png"):
            _fail("output.raw_format", self.raw_format, 'must be "jpeg" or "png"')
        if not 1 <= self.jpeg_quality <= 100:
            _fail("output.jpeg_quality", self.jpeg_quality, "must be in 1..100")


@dataclass(frozen=True)
class Pipeline:
    source: SourceConfig = field(default_factory=SourceConfig)
    actions: ActionsConfig = field(default_factory=ActionsConfig)
    language: LanguageConfig = field(default_factory=LanguageConfig)
    episodes: EpisodesConfig = field(default_factory=EpisodesConfig)
    goal: GoalConfig = field(default_factory=GoalConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    name: str = "default"

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict, echoed into every output (manifest, checkpoints). Keys added
        after the first manifests are listed only when set, so a pipeline that does not use
        them echoes the same bytes as before (a one-camera relabel's manifest included)."""
        out = _jsonable(dataclasses.asdict(self))
        for section, key, default in _LISTED_WHEN_SET:
            if out[section][key] == default:
                del out[section][key]
        return out

    @property
    def cameras(self) -> tuple[str, ...]:
        """The topics (camera keys) of a several-camera pipeline, as listed; () for one camera
        (``image_topics`` of one topic is ``image_topic``: its shards are one camera's)."""
        topics = self.source.image_topics or ()
        return topics if len(topics) > 1 else ()

    @property
    def goal_topic(self) -> str | None:
        """The topic of the camera that makes the goal: ``goal_camera``, else the first listed."""
        topics, goal = self.source.image_topics, self.source.goal_camera
        if not topics:
            return self.source.image_topic
        if goal is None:
            return topics[0]
        return goal if goal in topics else next(t for t in topics if camera_name(t) == goal)

    def replace(self, **sections: Any) -> Pipeline:
        return dataclasses.replace(self, **sections)


_LISTED_WHEN_SET = (("source", "image_topics", None), ("source", "goal_camera", None),
                    ("goal", "view", None), ("goal", "size", 0))


def _jsonable(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value



_SECTIONS = {
    "source": SourceConfig,
    "actions": ActionsConfig,
    "language": LanguageConfig,
    "episodes": EpisodesConfig,
    "goal": GoalConfig,
    "augment": AugmentConfig,
    "output": OutputConfig,
}


def load_schema(name: str) -> dict[str, Any]:
    return json.loads((SCHEMA_DIR / name).read_text())


def pipeline_from_dict(data: Mapping[str, Any], name: str = "pipeline") -> Pipeline:
    """Validate ``data`` (the parsed TOML) and build the Pipeline."""
    _validate(data, name)
    sections = {key: cls(**data.get(key, {})) for key, cls in _SECTIONS.items()}
    return Pipeline(**sections, name=str(data.get("name", name)))


def _validate(data: Mapping[str, Any], name: str) -> None:
    import jsonschema

    validator = jsonschema.Draft202012Validator(load_schema("pipeline.schema.json"))
    errors = sorted(validator.iter_errors(dict(data)), key=lambda e: list(e.absolute_path))
    if not errors:
        return
    err = errors[0]
    where = ".".join(str(p) for p in err.absolute_path)
    if err.validator == "additionalProperties":
        known = set(err.schema.get("properties", {}))
        unknown = sorted(set(err.instance) - known)
        section = f" in [{where}]" if where else ""
        raise ConfigError(f"{name}: unknown key '{unknown[0]}'{section}")
    raise ConfigError(f"{name}: {where or 'top level'}: {err.message}")


def load_pipeline(path: str | Path | None = None) -> Pipeline:
    """The pipeline in ``path``, or the auto-detecting default when None."""
    if path is None:
        return Pipeline()
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such pipeline file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from err
    try:
        return pipeline_from_dict(data, name=path.stem)
    except ConfigError as err:
        msg = str(err)
        prefix = f"{path.stem}: "
        raise ConfigError(f"{path}: {msg.removeprefix(prefix)}") from None
    except TypeError as err:  # a key the schema allowed but the dataclass does not know
        raise ConfigError(f"{path}: {err}") from err
