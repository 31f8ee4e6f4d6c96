"""Recordings -> Episodes: choose the topics, read the file once, align, cut, build.

``read_recording`` raises on a file that yields no episode; when a recording is cut into several
episodes (``episodes.split = "gap" | "topic"``), one that is too short (fewer than
``episodes.min_frames`` frames) is dropped and counted (a logged warning, ``skipped_episodes`` in
the others' meta, a per-episode ``on_error`` call from ``open_episodes``) rather than failing the
whole file; with ``split = "file"`` a short recording is an error.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sketchify.episodes import align as al
from sketchify.episodes.errors import EpisodeError, ImageDecodeError, RecordingError
from sketchify.episodes.formats import detect_format, find_recordings
from sketchify.episodes.images import raw_to_rgb
from sketchify.episodes.lerobot import (
    LeRobotTopicError,
    inspect_dataset,
    is_lerobot_root,
    iter_dataset,
    read_dataset,
)
from sketchify.episodes.messages import (
    IMAGE_TYPES,
    STRING_TYPES,
    CompressedImageMsg,
    RawImageMsg,
    header_stamp,
    image_of,
    is_angle,
    text_of,
    vector_of,
)
from sketchify.episodes.model import Episode, Frame, safe_id
from sketchify.episodes.sources import TopicInfo, open_source
from sketchify.errors import SketchifyError
from sketchify.io import one_line
from sketchify.pipeline import Pipeline, camera_name

log = logging.getLogger("sketchify.episodes")

LANGUAGE_WORDS = ("instruction", "language", "task")
ErrorCallback = Callable[[Path, RecordingError], None]


class TopicSelectionError(RecordingError):
    """The pipeline cannot tell which topic to use (image or action topic missing or ambiguous):
    the file itself is readable. An error for reading, a warning for ``inspect``."""


# -- topic selection --------------------------------------------------------------------------


@dataclass
class Selection:
    image: str | None = None
    image_error: TopicSelectionError | None = None
    action: str | None = None  # the action topic, or the derive_from state topic
    derive: bool = False
    action_error: TopicSelectionError | None = None
    state: str | None = None
    language: str | None = None
    marker: str | None = None
    cameras: list[str] = field(default_factory=list)  # several cameras: every one, image among them


def _find(name: str, topics: dict[str, TopicInfo]) -> str | None:
    """The recording's spelling of topic ``name``; a leading slash is optional on both sides."""
    if name in topics:
        return name
    bare = name.lstrip("/")
    return next((t for t in topics if t.lstrip("/") == bare), None)


def _names(items: Iterable[str], limit: int = 8) -> str:
    items = sorted(items)
    shown = ", ".join(items[:limit])
    return shown + (f", ... ({len(items)} in all)" if len(items) > limit else "") if items else "none"


def select_topics(path: Path, topics: dict[str, TopicInfo], pipeline: Pipeline) -> Selection:
    sel = Selection()
    images = [t for t, info in topics.items() if info.type in IMAGE_TYPES]
    want = pipeline.goal_topic
    if pipeline.cameras:
        _select_cameras(path, topics, pipeline, sel, images)
    elif want is not None:
        sel.image = _find(want, topics)
        if sel.image is None:
            sel.image_error = TopicSelectionError(path, f"image topic {want} not in recording (image topics: {_names(images)})")
        elif topics[sel.image].type not in IMAGE_TYPES:
            sel.image_error = TopicSelectionError(path, f"{want} is {topics[sel.image].type}, not an image type")
            sel.image = None
    elif len(images) == 1:
        sel.image = images[0]
    elif not images:
        sel.image_error = TopicSelectionError(path, f"no image topic (topics: {_names(topics)})")
    else:
        sel.image_error = TopicSelectionError(
            path, f"several image topics, set source.image_topic to one of: {_names(images, 20)}"
        )
    _select_actions(path, topics, pipeline, sel, images)
    sel.state = _required(path, topics, pipeline.actions.state_topic, "actions.state_topic")
    if pipeline.language.text is None:
        if pipeline.language.topic is not None:
            sel.language = _required(path, topics, pipeline.language.topic, "language.topic")
        else:
            sel.language = _auto_language(topics)
    if pipeline.episodes.split == "topic":
        marker = pipeline.episodes.marker_topic or ""
        sel.marker = _find(marker, topics)
        if sel.marker is None:
            log.warning("%s: marker topic %s not in recording: one episode", path, marker)
    return sel


def _select_cameras(path: Path, topics: dict[str, TopicInfo], pipeline: Pipeline, sel: Selection, images: list[str]) -> None:
    """``source.image_topics``: every listed topic must be an image topic of the recording."""
    for want in pipeline.cameras:
        found = _find(want, topics)
        if found is None or topics[found].type not in IMAGE_TYPES:
            why = "not in recording" if found is None else f"is {topics[found].type}, not an image type"
            sel.image_error = TopicSelectionError(path, f"image topic {want} of source.image_topics {why} (image topics: {_names(images)})")
            sel.cameras = []
            return
        sel.cameras.append(found)
    sel.image = sel.cameras[list(pipeline.cameras).index(pipeline.goal_topic)]


def _select_actions(path: Path, topics: dict[str, TopicInfo], pipeline: Pipeline, sel: Selection, images: list[str]) -> None:
    cfg = pipeline.actions
    if cfg.derive_from is not None or cfg.topic is not None:
        want = cfg.derive_from or cfg.topic or ""
        key = "actions.derive_from" if cfg.derive_from else "actions.topic"
        sel.derive = cfg.derive_from is not None
        sel.action = _find(want, topics)
        if sel.action is None:
            sel.action_error = TopicSelectionError(path, f"{key} {want} not in recording (topics: {_names(topics)})")
        return
    found = [t for t in topics if "action" in t.lower() and t not in images]
    if len(found) == 1:
        sel.action = found[0]
    elif not found:
        sel.action_error = TopicSelectionError(
            path, "no action topic (none named like 'action'): set actions.topic or actions.derive_from"
        )
    else:
        sel.action_error = TopicSelectionError(
            path, f"several topics named like 'action', set actions.topic to one of: {_names(found)}"
        )


def _required(path: Path, topics: dict[str, TopicInfo], name: str | None, key: str) -> str | None:
    if name is None:
        return None
    found = _find(name, topics)
    if found is None:
        raise RecordingError(path, f"{key} {name} not in recording (topics: {_names(topics)})")
    return found


def _auto_language(topics: dict[str, TopicInfo]) -> str | None:
    """A topic named like instruction / language / task (not an image); String types first."""
    found = [
        t
        for t, info in topics.items()
        if any(w in t.lower() for w in LANGUAGE_WORDS) and info.type not in IMAGE_TYPES
    ]
    if len(found) > 1:
        found = [t for t in found if topics[t].type in STRING_TYPES or topics[t].encoding == "json"] or found
    if len(found) > 1:
        found = [t for t in found if "instruction" in t.lower()] or found
    if len(found) == 1:
        return found[0]
    if found:
        log.warning("several instruction-like topics (%s): set language.topic", _names(found))
    return None


# -- collecting streams -----------------------------------------------------------------------


@dataclass
class Stream:
    """One topic's messages as read: log time, own stamp (log time when it has none), item."""

    topic: str
    log_ns: list[int] = field(default_factory=list)
    stamp_ns: list[int] = field(default_factory=list)
    items: list[Any] = field(default_factory=list)
    names: tuple[str, ...] | None = None

    def times(self, mode: str) -> np.ndarray:
        return np.asarray(self.stamp_ns if mode == "header" else self.log_ns, np.int64)


class ImageSpill:
    """Compressed frames parked in an anonymous temporary file while a recording is read, so
    memory does not follow the recording's length: ``SpilledFrame.data`` reads one frame back."""

    def __init__(self) -> None:
        import tempfile

        # unlinked already; closed with the last frame that refers to it
        self._file = tempfile.TemporaryFile(prefix="sketchify-frames-")  # noqa: SIM115
        self._size = 0

    def put(self, data: bytes) -> tuple[int, int]:
        offset = self._size
        self._file.write(data)
        self._size += len(data)
        return offset, len(data)

    def get(self, offset: int, length: int) -> bytes:
        import os

        self._file.flush()
        data = os.pread(self._file.fileno(), length, offset)
        if len(data) != length:
            raise EpisodeError(f"frame spill file cut short at byte {offset + len(data)}")
        return data


@dataclass(frozen=True, eq=False)
class SpilledFrame:
    """A compressed frame whose bytes wait in an ``ImageSpill``: a Frame in every way a reader
    of ``format``, ``data``, ``pixels``, ``is_compressed`` and ``rgb()`` can tell."""

    format: str  # "jpeg" | "png"
    spill: ImageSpill
    offset: int
    length: int
    pixels: None = None
    is_compressed: bool = True

    @property
    def data(self) -> bytes:
        return self.spill.get(self.offset, self.length)

    def rgb(self, max_pixels: int | None = None) -> np.ndarray:
        from sketchify.episodes.images import decode_compressed

        return decode_compressed(self.data, max_pixels=max_pixels)


@dataclass(frozen=True)
class _Spilled:
    """A stream item standing for a CompressedImageMsg whose bytes are in the spill."""

    format: str
    width: int
    height: int
    offset: int
    length: int


def _image_handler(
    path: Path, stream: Stream, msgtype: str, max_pixels: int, first_only: bool, spill: ImageSpill | None = None
):
    def handle(log_ns: int, msg: Any) -> bool:
        try:
            img = image_of(msg, msgtype, max_pixels)
        except ImageDecodeError as err:
            n = len(stream.items)
            raise RecordingError(path, f"{stream.topic}: image {n}: {err}") from None
        except (KeyError, TypeError, ValueError) as err:
            raise RecordingError(path, f"{stream.topic}: malformed {msgtype}: {one_line(err)}") from None
        stamp = header_stamp(msg)
        stream.log_ns.append(log_ns)
        stream.stamp_ns.append(log_ns if stamp is None else stamp)
        if spill is not None and isinstance(img, CompressedImageMsg):
            img = _Spilled(img.format, img.width, img.height, *spill.put(img.data))
        stream.items.append(img)
        return first_only

    return handle


def _vector_handler(path: Path, stream: Stream, msgtype: str, field_path: str | None, joint_field: str):
    first: list[int] = []

    def handle(log_ns: int, msg: Any) -> None:
        n = len(stream.items)
        try:
            values, names = vector_of(msg, msgtype, field_path, joint_field)
        except (KeyError, IndexError, TypeError, ValueError) as err:
            where = f"field {field_path!r}" if field_path else msgtype
            raise RecordingError(path, f"{stream.topic}: message {n}: cannot read {where}: {one_line(err)}") from None
        if not first:
            first.append(values.size)
            stream.names = names
        elif names is not None and stream.names is not None and names != stream.names:
            values = _reorder(path, stream, values, names, n)
        if values.size != first[0]:
            raise RecordingError(path, f"{stream.topic}: message {n} has {values.size} values, the first had {first[0]}")
        stamp = header_stamp(msg)
        stream.log_ns.append(log_ns)
        stream.stamp_ns.append(log_ns if stamp is None else stamp)
        stream.items.append(values)

    return handle


def _reorder(path: Path, stream: Stream, values: np.ndarray, names: tuple[str, ...], n: int) -> np.ndarray:
    """JointState publishers may list joints in another order: put them in the first message's."""
    assert stream.names is not None
    if set(names) != set(stream.names):
        raise RecordingError(path, f"{stream.topic}: message {n} names {_names(names)}, the first named {_names(stream.names)}")
    pos = {name: i for i, name in enumerate(names)}
    return values[[pos[name] for name in stream.names]]


def _text_handler(stream: Stream):
    def handle(log_ns: int, msg: Any) -> None:
        text = text_of(msg)
        if text is None:
            return
        stamp = header_stamp(msg) if not isinstance(msg, str) else None
        stream.log_ns.append(log_ns)
        stream.stamp_ns.append(log_ns if stamp is None else stamp)
        stream.items.append(text)

    return handle


def _marker_handler(stream: Stream):
    def handle(log_ns: int, msg: Any) -> None:
        stamp = header_stamp(msg) if not isinstance(msg, str | int | float) else None
        stream.log_ns.append(log_ns)
        stream.stamp_ns.append(log_ns if stamp is None else stamp)
        stream.items.append(None)

    return handle


@dataclass
class Streams:
    image: Stream | None = None
    action: Stream | None = None
    state: Stream | None = None
    language: Stream | None = None
    marker: Stream | None = None
    other_images: dict[str, Stream] = field(default_factory=dict)
    views: dict[str, Stream] = field(default_factory=dict)  # several cameras: the others than image


def collect(
    src: Any, sel: Selection, pipeline: Pipeline, all_images: bool = False, spill: ImageSpill | None = None
) -> Streams:
    """Read the selected topics in one pass over the file (compressed frames into ``spill``
    when one is given)."""
    topics, path = src.topics, src.path
    max_px = pipeline.source.max_pixels
    out = Streams()
    handlers: dict[str, Any] = {}
    if sel.image is not None:
        out.image = Stream(sel.image)
        handlers[sel.image] = _image_handler(path, out.image, topics[sel.image].type, max_px, False, spill)
    for t in sel.cameras:
        if t != sel.image:
            out.views[t] = s = Stream(t)
            handlers[t] = _image_handler(path, s, topics[t].type, max_px, False, spill)
    if all_images:
        for t, info in topics.items():
            if info.type in IMAGE_TYPES and t != sel.image and t not in out.views:
                out.other_images[t] = s = Stream(t)
                handlers[t] = _image_handler(path, s, info.type, max_px, True)
    if sel.image is None or sel.action is None:
        src.read(handlers)
        return out
    cfg = pipeline.actions
    out.action = Stream(sel.action)
    field_path = None if sel.derive else cfg.field
    handlers[sel.action] = _vector_handler(path, out.action, topics[sel.action].type, field_path, cfg.joint_field)
    if sel.state is not None:
        if sel.state == sel.action:
            out.state = out.action
        else:
            out.state = Stream(sel.state)
            handlers[sel.state] = _vector_handler(path, out.state, topics[sel.state].type, None, cfg.joint_field)
    if sel.language is not None:
        out.language = Stream(sel.language)
        handlers[sel.language] = _text_handler(out.language)
    if sel.marker is not None:
        out.marker = Stream(sel.marker)
        handlers[sel.marker] = _marker_handler(out.marker)
    src.read(handlers)
    return out


# -- planning episodes ------------------------------------------------------------------------


@dataclass
class EpisodePlan:
    """An episode before its raw frames are converted to pixels."""

    id: str
    frame_index: np.ndarray  # int64 (T,) into the image stream (time-sorted)
    stamps_ns: np.ndarray  # int64 (T,)
    actions: np.ndarray  # float32 (T, A)
    action_names: tuple[str, ...]
    state: np.ndarray | None
    state_names: tuple[str, ...]
    instruction: str | None
    meta: dict[str, Any]
    view_index: dict[str, np.ndarray] = field(default_factory=dict)  # other camera -> (T,) into its stream


def _sorted_times(path: Path, stream: Stream, mode: str, strict: bool) -> tuple[np.ndarray, np.ndarray]:
    """(times, order): the stream's times in file/log order made non-decreasing, with a warning."""
    log_order = al.time_order(np.asarray(stream.log_ns, np.int64))
    base = log_order if log_order is not None else np.arange(len(stream.items))
    times = stream.times(mode)[base]
    order = al.time_order(times)
    if order is not None:
        back = int(np.sum(times[1:] < times[:-1]))
        reason = f"{stream.topic}: {mode} stamps go backwards {back} time(s)"
        if strict:
            raise RecordingError(path, f"{reason} (source.strict)")
        log.warning("%s: %s; sorted by stamp", path, reason)
        base, times = base[order], times[order]
    return times, base


def recording_id(path: Path) -> str:
    return safe_id(path.name if path.is_dir() else path.stem)


@dataclass
class _Aligned:
    """The collected streams, time-sorted, ready to be cut into episodes."""

    frame_ns: np.ndarray  # int64 (F,)
    frame_ix: np.ndarray  # int64 (F,) into the image stream
    act_ns: np.ndarray  # int64 (N,)
    act_values: np.ndarray  # (N, A)
    action_names: tuple[str, ...]
    angle_dims: np.ndarray  # bool (A,): differenced on the circle when actions are derived
    state_ns: np.ndarray | None
    state_values: np.ndarray | None  # (M, S)
    state_names: tuple[str, ...]
    lang_ns: np.ndarray | None
    lang_text: list[str]
    views: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # topic -> (times, index)


def _prepare(path: Path, sel: Selection, streams: Streams, pipeline: Pipeline) -> _Aligned:
    src, cfg = pipeline.source, pipeline.actions
    image, action = streams.image, streams.action
    assert image is not None and action is not None
    frame_ns, frame_ix = _sorted_times(path, image, src.time, src.strict)
    if frame_ns.size == 0:
        raise RecordingError(path, f"{image.topic}: no image messages")
    if not action.items:
        raise TopicSelectionError(path, f"{action.topic}: no messages")
    act_ns, act_ix = _sorted_times(path, action, src.time, src.strict)
    act_values = np.stack(action.items)[act_ix]  # (N, A)
    dim = act_values.shape[1]
    source_names = action.names if action.names is not None and len(action.names) == dim else ()
    state_ns = state_values = None
    state_names: tuple[str, ...] = ()
    if streams.state is not None:
        if not streams.state.items:
            raise RecordingError(path, f"{streams.state.topic}: no messages")
        state_ns, st_ix = _sorted_times(path, streams.state, src.time, src.strict)
        state_values = np.stack(streams.state.items)[st_ix]
        state_names = _state_names(streams.state, state_values.shape[1])
    lang_ns, lang_text = _language(path, streams.language, src.time, src.strict)
    views = {}
    for topic, stream in streams.views.items():
        views[topic] = _sorted_times(path, stream, src.time, src.strict)
        if views[topic][0].size == 0:
            raise RecordingError(path, f"{topic}: no image messages")
    return _Aligned(
        frame_ns, frame_ix, act_ns, act_values,
        action_names=_action_names(path, action, dim, cfg.names),
        angle_dims=np.array([is_angle(n) for n in source_names] or [False] * dim, bool),
        state_ns=state_ns, state_values=state_values, state_names=state_names, lang_ns=lang_ns, lang_text=lang_text,
        views=views,
    )  # fmt: skip


def plan_episodes(
    path: Path, fmt: str, sel: Selection, streams: Streams, pipeline: Pipeline
) -> tuple[list[EpisodePlan], list[RecordingError]]:
    """Episodes (and the per-episode failures of a split recording) from the collected streams."""
    ep = pipeline.episodes
    data = _prepare(path, sel, streams, pipeline)
    marker_ns = streams.marker.times(pipeline.source.time) if streams.marker is not None else None
    parts = al.segments(data.frame_ns, ep.split, round(ep.gap_s * 1e9), marker_ns)
    base_id = recording_id(path)
    plans: list[EpisodePlan] = []
    failures: list[RecordingError] = []
    for k, seg in enumerate(parts):
        ep_id = f"{base_id}_{k:03d}" if len(parts) > 1 else base_id
        plan = _plan_segment(path, ep_id, seg, data, sel, pipeline)
        if isinstance(plan, RecordingError):
            failures.append(plan)
            continue
        plan.meta.update(_meta(path, fmt, streams, pipeline, plan, sel), segment=k)
        plans.append(plan)
    for plan in plans:
        plan.meta["recording_segments"] = len(parts)
        plan.meta["skipped_episodes"] = len(failures)
    return plans, failures


def _plan_segment(
    path: Path, ep_id: str, seg: np.ndarray, data: _Aligned, sel: Selection, pipeline: Pipeline
) -> EpisodePlan | RecordingError:
    """One episode from the frames ``seg``: align, drop frames without action (or state)."""
    cfg, min_frames = pipeline.actions, pipeline.episodes.min_frames
    skew = round(cfg.max_skew_ms * 1e6)
    t = data.frame_ns[seg]
    a_idx, a_ok = al.align(t, data.act_ns, cfg.align, skew)
    keep = a_ok.copy()
    s_idx, s_ok = None, np.ones_like(a_ok)
    if data.state_ns is not None:
        s_idx, s_ok = al.align(t, data.state_ns, cfg.align, skew)
        keep &= s_ok
    # Other cameras: each one's frame nearest the goal camera's, within max_skew_ms, or the
    # frame is dropped as one without an action is.
    v_ok = np.ones_like(a_ok)
    v_idx = {}
    for topic, (ns, ix) in data.views.items():
        idx, ok = al.align(t, ns, "nearest", skew)
        v_idx[topic] = ix[idx]
        v_ok &= ok
    keep &= v_ok
    kept = int(keep.sum())
    dropped = int(seg.size - kept)
    if kept < min_frames:
        what = f"episode {ep_id}: " if ep_id != recording_id(path) else ""
        return RecordingError(
            path,
            f"{what}{kept} frame(s) with an action within {cfg.max_skew_ms:g} ms "
            f"({dropped} dropped), fewer than episodes.min_frames = {min_frames}",
        )
    vals = data.act_values[a_idx[keep]]  # (T, A)
    actions = al.derive_actions(vals.astype(np.float64), data.angle_dims) if sel.derive else vals
    state, state_names = None, ()
    if data.state_values is not None and s_idx is not None:
        state = data.state_values[s_idx[keep]].astype(np.float32)  # (T, S)
        state_names = data.state_names
    elif sel.derive:  # the derived-from stream is the state
        state, state_names = vals.astype(np.float32), data.action_names
    stamps = t[keep].astype(np.int64)
    instruction = pipeline.language.text
    if instruction is None and data.lang_ns is not None:
        i = al.pick_instruction(data.lang_ns, int(stamps[0]), int(stamps[-1]))
        instruction = None if i is None else data.lang_text[i]
    meta = {
        "dropped_frames": dropped,
        "dropped_no_action": int(seg.size - a_ok.sum()),
        "dropped_no_state": int(seg.size - s_ok.sum()),
    }
    if data.views:
        meta["dropped_no_camera"] = int(seg.size - v_ok.sum())
    return EpisodePlan(
        id=ep_id,
        frame_index=data.frame_ix[seg][keep].astype(np.int64),
        stamps_ns=stamps,
        actions=np.ascontiguousarray(actions, np.float32),
        action_names=data.action_names,
        state=state,
        state_names=state_names,
        instruction=instruction,
        meta=meta,
        view_index={topic: idx[keep].astype(np.int64) for topic, idx in v_idx.items()},
    )


def _meta(path: Path, fmt: str, streams: Streams, pipeline: Pipeline, plan: EpisodePlan, sel: Selection) -> dict[str, Any]:
    image = streams.image
    assert image is not None and streams.action is not None
    first = image.items[int(plan.frame_index[0])]
    cameras = {"image_topics": list(sel.cameras)} if sel.cameras else {}
    return cameras | {
        "recording": str(path),
        "format": fmt,
        "image_topic": image.topic,
        "image_encoding": first.format if isinstance(first, CompressedImageMsg | _Spilled) else first.encoding,
        "width": int(first.width),
        "height": int(first.height),
        "time": pipeline.source.time,
        "action_topic": streams.action.topic,
        "actions_derived": sel.derive,
        "state_topic": streams.state.topic if streams.state is not None else None,
        "language_topic": streams.language.topic if streams.language is not None else None,
        "align": pipeline.actions.align,
        "max_skew_ms": pipeline.actions.max_skew_ms,
        "split": pipeline.episodes.split,
    }


def _action_names(path: Path, stream: Stream, dim: int, configured: tuple[str, ...] | None) -> tuple[str, ...]:
    if configured is not None:
        if len(configured) != dim:
            raise RecordingError(path, f"actions.names has {len(configured)} names but {stream.topic} gives {dim} values")
        return tuple(configured)
    if stream.names is not None and len(stream.names) == dim:
        return tuple(stream.names)
    return tuple(f"a{i}" for i in range(dim))


def _state_names(stream: Stream | None, dim: int) -> tuple[str, ...]:
    if stream is not None and stream.names is not None and len(stream.names) == dim:
        return tuple(stream.names)
    return tuple(f"s{i}" for i in range(dim))


def _language(path: Path, stream: Stream | None, mode: str, strict: bool) -> tuple[np.ndarray | None, list[str]]:
    if stream is None or not stream.items:
        return None, []
    times, order = _sorted_times(path, stream, mode, strict)
    return times, [stream.items[int(i)] for i in order]


# -- building episodes --------------------------------------------------------------------------


def build_episode(
    path: Path, plan: EpisodePlan, image: Stream, max_pixels: int, spill: ImageSpill | None = None,
    views: dict[str, Stream] | None = None,
) -> Episode:
    frames = _frames(path, plan.frame_index, image, max_pixels, spill)
    named: dict[str, tuple[Any, ...]] = {}
    meta = plan.meta
    if views:  # several cameras, by camera name; the goal camera's frames are ``frames``
        topics = {image.topic: image, **views}
        order = plan.meta["image_topics"]
        names = {camera_name(t): t for t in order}
        for name, topic in names.items():
            if topic == image.topic:
                named[name] = tuple(frames)
            else:
                named[name] = tuple(_frames(path, plan.view_index[topic], topics[topic], max_pixels, spill))
        meta = {**plan.meta, "camera_topics": names}
    return Episode(
        id=plan.id,
        source=(str(path),),
        stamps_ns=plan.stamps_ns,
        frames=named[camera_name(image.topic)] if named else tuple(frames),
        actions=plan.actions,
        action_names=plan.action_names,
        state=plan.state,
        state_names=plan.state_names,
        instruction=plan.instruction,
        meta=meta,
        views=named,
        goal_camera=camera_name(image.topic) if named else None,
    )


def _frames(path: Path, index: np.ndarray, image: Stream, max_pixels: int, spill: ImageSpill | None) -> list[Any]:
    frames: list[Any] = []
    for i in index:
        img = image.items[int(i)]
        if isinstance(img, _Spilled):
            assert spill is not None
            frames.append(SpilledFrame(img.format, spill, img.offset, img.length))
            continue
        if isinstance(img, CompressedImageMsg):
            frames.append(Frame(format=img.format, data=img.data))
            continue
        assert isinstance(img, RawImageMsg)
        try:
            pixels = raw_to_rgb(img.encoding, img.width, img.height, img.step, img.data, img.is_bigendian, max_pixels)
        except ImageDecodeError as err:
            raise RecordingError(path, f"{image.topic}: image {int(i)}: {err}") from None
        frames.append(Frame(format="raw", pixels=pixels))
    return frames


def _read(path: Path, pipeline: Pipeline, spill: bool = False) -> tuple[list[Episode], list[RecordingError]]:
    fmt = detect_format(path)
    if fmt == "lerobot":  # a dataset root: many episodes, each read from its own rows and video
        return read_dataset(path, pipeline)
    with open_source(path, fmt) as src:
        sel = select_topics(path, src.topics, pipeline)
        if sel.image_error is not None:
            raise sel.image_error
        if sel.action_error is not None:
            raise sel.action_error
        parked = ImageSpill() if spill else None
        streams = collect(src, sel, pipeline, spill=parked)
    plans, failures = plan_episodes(path, fmt, sel, streams, pipeline)
    assert streams.image is not None
    max_px = pipeline.source.max_pixels
    episodes = [build_episode(path, p, streams.image, max_px, parked, streams.views) for p in plans]
    return episodes, failures


def read_recording(path: str | Path, pipeline: Pipeline | None = None) -> list[Episode]:
    """The episodes of one recording; RecordingError ("<file>: <reason>") when it yields none."""
    path = Path(path)
    pipeline = pipeline or Pipeline()
    if not path.exists():
        raise RecordingError(path, "no such file or directory")
    episodes, failures = _read(path, pipeline)
    if not episodes:
        raise failures[0] if failures else RecordingError(path, "no episodes")
    for err in failures:
        log.warning("%s (skipped)", err)
    return episodes


def open_episodes(
    paths: Iterable[str | Path],
    pipeline: Pipeline | None = None,
    on_error: ErrorCallback | None = None,
    *,
    spill_frames: bool = False,
) -> Iterator[Episode]:
    """Every episode of every recording under ``paths``, one recording in memory at a time.

    With ``spill_frames`` the compressed frames wait in a temporary file instead of memory
    (their ``data`` is read back when asked for), so a long recording does not grow the
    process: what ``sketchify relabel`` uses.

    A recording that fails calls ``on_error(path, err)`` and the rest are still read (without
    ``on_error`` the error is raised). So does each too-short episode of a split recording
    (without ``on_error`` it is logged and skipped, as in ``read_recording``).
    """
    pipeline = pipeline or Pipeline()
    recordings: list[Path] = []
    for raw in paths:
        try:
            recordings.extend(find_recordings([raw]))
        except RecordingError as err:
            if on_error is None:
                raise
            on_error(Path(raw), err)
    for path in sorted(set(recordings), key=str):
        if is_lerobot_root(path):  # many episodes: streamed, one in memory at a time
            yield from stream_dataset(path, pipeline, on_error)
            continue
        try:
            episodes, failures = _read(path, pipeline, spill_frames)
            if not episodes:
                raise failures[0] if failures else RecordingError(path, "no episodes")
        except RecordingError as err:
            if on_error is None:
                raise
            on_error(path, err)
            continue
        for err in failures:
            if on_error is None:
                log.warning("%s (skipped)", err)
            else:
                on_error(path, err)
        yield from episodes


def stream_dataset(
    path: Path, pipeline: Pipeline, on_error: ErrorCallback | None, select: tuple[int, int] | None = None
) -> Iterator[Episode]:
    """A LeRobot dataset's episodes (``select``: a [start, stop) slice of its metadata's) as they
    are read; a bad episode is reported like a split recording's short one, a dataset that
    cannot be opened like a bad recording."""
    try:
        for item in iter_dataset(path, pipeline, select):
            if isinstance(item, Episode):
                yield item
            elif on_error is None:
                log.warning("%s (skipped)", item)
            else:
                on_error(path, item)
    except RecordingError as err:
        if on_error is None:
            raise
        on_error(path, err)


# -- planning from indexes ----------------------------------------------------------------------


def index_episode_count(path: Path, pipeline: Pipeline) -> int:
    """The episodes a recording will give, from its index or metadata only: no message payload
    is read (a LeRobot dataset: its episode metadata). Exact with ``episodes.split = "file"``
    and for LeRobot; an estimate for a split recording (gaps between the image topic's log
    times, or the marker count; 1 where the index holds no times), good enough to cut work.
    Raises RecordingError for a recording that cannot be opened."""
    if (path / "meta" / "info.json").is_file():
        from sketchify.episodes.lerobot import LeRobotDataset

        return len(LeRobotDataset(path).episodes)
    split = pipeline.episodes.split
    if split == "file":
        return 1
    with open_source(path, detect_format(path)) as src:
        sel = select_topics(path, src.topics, pipeline)
        if sel.image is None or sel.action is None:
            return 0  # the worker reports why
        frames = src.index_times(sel.image)
        if not frames:  # no times in the index (ROS 2, or an MCAP without message indexes)
            return 1
        frame_ns = np.sort(np.asarray(frames, np.int64))
        if split == "gap":
            return len(al.segments(frame_ns, "gap", round(pipeline.episodes.gap_s * 1e9)))
        marks = src.index_times(sel.marker) if sel.marker is not None else []
        return len(al.segments(frame_ns, "topic", 0, np.asarray(marks or [], np.int64)))


# -- inspect ------------------------------------------------------------------------------------


def _image_entry(stream: Stream) -> dict[str, Any] | None:
    if not stream.items:
        return {"topic": stream.topic, "width": None, "height": None, "encoding": None}
    img = stream.items[0]
    enc = img.format if isinstance(img, CompressedImageMsg) else img.encoding
    return {"topic": stream.topic, "width": int(img.width), "height": int(img.height), "encoding": enc}


def inspect_recording(path: str | Path, pipeline: Pipeline | None = None) -> dict[str, Any]:
    """The ``inspect --json`` entry of one recording (docs/design.md); never raises for a bad file.

    ``error`` is the one-line reason a file yields no episodes (unreadable or corrupt, undecodable
    images, too few frames, ...). A readable file whose image or action topic the pipeline cannot
    pick (none, or several candidates) is not an error: its topics and images are listed,
    ``episodes`` is empty and the reason is in ``warnings`` (``inspect --strict`` makes it one).
    """
    path = Path(path)
    pipeline = pipeline or Pipeline()
    entry: dict[str, Any] = {
        "path": str(path),
        "format": None,
        "profile": None,
        "duration_s": None,
        "error": None,
        "warnings": [],
        "topics": [],
        "image": None,
        "images": [],
        "episodes": [],
    }
    try:
        _inspect_into(entry, path, pipeline)
    except (TopicSelectionError, LeRobotTopicError) as err:
        entry["warnings"].append(str(err))
    except SketchifyError as err:
        entry["error"] = str(err)
    return entry


def _inspect_into(entry: dict[str, Any], path: Path, pipeline: Pipeline) -> None:
    if not path.exists():
        raise RecordingError(path, "no such file or directory")
    fmt = entry["format"] = detect_format(path)
    if fmt == "lerobot":
        inspect_dataset(entry, path, pipeline)
        return
    with open_source(path, fmt) as src:
        entry["profile"] = src.profile
        entry["duration_s"] = None if src.duration_s is None else round(src.duration_s, 6)
        entry["topics"] = _topic_list(src.topics)
        sel = select_topics(path, src.topics, pipeline)
        streams = collect(src, sel, pipeline, all_images=True)
        entry["topics"] = _topic_list(src.topics)  # exact counts now that the file was read
    images = dict(streams.other_images)
    if streams.image is not None:
        images[streams.image.topic] = streams.image
        entry["image"] = _image_entry(streams.image)
    entry["images"] = [_image_entry(images[t]) for t in sorted(images)]
    problems = [e for e in (sel.image_error, sel.action_error) if e is not None]
    if problems:
        entry["warnings"].extend(str(e) for e in problems[1:])
        raise problems[0]
    plans, failures = plan_episodes(path, fmt, sel, streams, pipeline)
    entry["warnings"].extend(str(err) for err in failures)
    if not plans:
        raise failures[0] if failures else RecordingError(path, "no episodes")
    entry["episodes"] = [
        {
            "id": p.id,
            "frames": int(p.stamps_ns.size),
            "action_dim": int(p.actions.shape[1]),
            "start_ns": int(p.stamps_ns[0]),
            "end_ns": int(p.stamps_ns[-1]),
            "instruction": p.instruction,
            "action_names": list(p.action_names),
            "state_dim": int(p.state.shape[1]) if p.state is not None else None,
            "dropped_frames": int(p.meta["dropped_frames"]),
        }
        for p in plans
    ]


def _topic_list(topics: dict[str, TopicInfo]) -> list[dict[str, Any]]:
    return [
        {"name": t.name, "type": t.type, "count": t.count, "encoding": t.encoding}
        for t in sorted(topics.values(), key=lambda t: t.name)
    ]
