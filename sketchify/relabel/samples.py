"""Sample building: an Episode and its goal (T + A) -> the members of one shard sample.

The frames are not gathered into one object: ``SampleHead`` holds what is written before the
frames (and after them: the sketch, state and timestamps), and ``obs_members`` yields the frames
one at a time, so a shard writer streams them straight into the tar.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from sketchify.episodes.model import Episode, Frame
from sketchify.errors import SketchifyError
from sketchify.goals.augment import GoalSketch
from sketchify.pipeline import Pipeline
from sketchify.relabel.errors import RelabelError

META_VERSION = 1
# Fixed, so the bytes never follow an OpenCV default; level 1 is 4x faster than 6, 15% larger.
PNG_COMPRESSION = 1


@dataclass(frozen=True)
class Failure:
    """One ``failures.jsonl`` line: a recording (episode None) or one episode that failed."""

    path: str
    episode: str | None
    reason: str

    def to_dict(self) -> dict[str, Any]:
        return {"path": self.path, "episode": self.episode, "reason": self.reason}

    @classmethod
    def of(cls, path: str, episode: str | None, err: BaseException) -> Failure:
        # RecordingError carries the bare reason; the path has its own field.
        text = str(getattr(err, "reason", None) or err).strip()
        reason = text.splitlines()[0] if text else type(err).__name__
        if not isinstance(err, SketchifyError):
            reason = f"{type(err).__name__}: {reason}"
        return cls(str(path), episode, reason)


@dataclass(frozen=True)
class GoalFrame:
    """An episode waiting for T: its key, the goal frame's index and decoded pixels."""

    path: str
    key: str
    episode: Episode
    index: int
    rgb: np.ndarray  # uint8 (H, W, 3): the goal's view of the frame (the frame, without [goal] view)
    frame_shape: tuple[int, int] = (0, 0)  # (H, W) of the frame itself


@dataclass(frozen=True, eq=False)
class SampleHead:
    """Everything of a sample but its frames (which stream from ``episode``)."""

    key: str
    episode: Episode
    meta: dict[str, Any]
    goal_jpg: bytes
    sketch_png: bytes
    raw_format: str
    jpeg_quality: int


def goal_frame(path: str, key: str, ep: Episode, pipeline: Pipeline) -> GoalFrame:
    from sketchify.goals.augment import view_crop

    index = ep.goal_index(pipeline.goal.frame)
    rgb = ep.frames[index].rgb(pipeline.source.max_pixels)
    return GoalFrame(path, key, ep, index, view_crop(rgb, pipeline.goal.view, pipeline.goal.size),
                     (int(rgb.shape[0]), int(rgb.shape[1])))


def sample_head(
    g: GoalFrame, goal: GoalSketch, pipeline: Pipeline, seed: int, translator_sha256: str | None
) -> SampleHead:
    out = pipeline.output
    ep, index = g.episode, g.index
    frame = ep.frames[index]
    cut = pipeline.goal.view is not None or pipeline.goal.size > 0  # g.rgb is the goal's view
    copied = frame.format == "jpeg" and not cut
    goal_jpg = frame.data if copied else encode(g.rgb, "jpeg", out.jpeg_quality)
    assert goal_jpg is not None
    h, w = g.frame_shape if cut else g.rgb.shape[:2]
    formats = sorted({f.format for f in ep.frames})
    image: dict[str, Any] = {
        "topic": _image_topic(ep, pipeline),
        "width": int(w),
        "height": int(h),
        "format": formats[0] if len(formats) == 1 else frame.format,
        "stored_as": obs_extension(frame, out.raw_format),
    }
    if "raw" in formats:
        image["raw_encoding"] = {"format": out.raw_format, "jpeg_quality": out.jpeg_quality}
    meta = {
        "version": META_VERSION,
        "id": g.key,
        "episode_id": ep.id,
        "source": list(ep.source),
        "instruction": ep.instruction,
        "action_names": list(ep.action_names),
        "state_names": list(ep.state_names),
        "frames": len(ep),
        "start_ns": int(ep.stamps_ns[0]),
        "end_ns": int(ep.stamps_ns[-1]),
        "image": image,
        "goal": {
            "index": int(index),
            "kind": goal.kind,
            "params": jsonable(goal.params),
            "copied": copied,
            # Only when set (so outputs without a view keep their bytes): the square of the frame
            # the goal shows, and its side in pixels.
            **({"view": list(pipeline.goal.view or (0.0, 0.0, 1.0)), "size": int(g.rgb.shape[0])} if cut else {}),
        },
        "seed": seed,
        "pipeline": pipeline.name,
        "translator_sha256": translator_sha256,
        "episode_meta": jsonable(dict(ep.meta)),
    }
    if ep.views:  # several cameras; a one-camera sample's meta stays as it was
        meta["cameras"] = [_camera_entry(ep, name, out.raw_format) for name in ep.views]
        meta["goal_camera"] = ep.goal_camera
    return SampleHead(
        key=g.key,
        episode=ep,
        meta=meta,
        goal_jpg=goal_jpg,
        sketch_png=encode(goal.image, "png", out.jpeg_quality),
        raw_format=out.raw_format,
        jpeg_quality=out.jpeg_quality,
    )


def obs_extension(frame: Frame, raw_format: str) -> str:
    if frame.format in ("jpeg", "png"):
        return "jpg" if frame.format == "jpeg" else "png"
    return "jpg" if raw_format == "jpeg" else "png"


def _camera_entry(ep: Episode, name: str, raw_format: str) -> dict[str, Any]:
    """A camera of a several-camera sample: its name, topic (camera key), size and format."""
    first = ep.views[name][0]
    h, w = frame_size(first)
    topics = ep.meta.get("camera_topics") or {}
    formats = sorted({f.format for f in ep.views[name]})
    return {
        "name": name,
        "topic": topics.get(name),
        "width": w,
        "height": h,
        "format": formats[0] if len(formats) == 1 else first.format,
        "stored_as": obs_extension(first, raw_format),
    }


def frame_size(frame: Frame) -> tuple[int, int]:
    """(H, W) of a frame from its header alone (JPEG SOF, PNG IHDR), without decoding it."""
    if frame.pixels is not None:
        return int(frame.pixels.shape[0]), int(frame.pixels.shape[1])
    data = frame.data
    assert data is not None
    if frame.format == "png":
        return int.from_bytes(data[20:24], "big"), int.from_bytes(data[16:20], "big")
    import simplejpeg

    h, w, _, _ = simplejpeg.decode_jpeg_header(data)
    return int(h), int(w)


def obs_members(head: SampleHead, camera: str | None = None) -> Iterator[tuple[str, bytes]]:
    """(extension, bytes) of each frame (of ``camera``, of a several-camera episode), one at a
    time (raw frames encoded as they go)."""
    frames = head.episode.frames if camera is None else head.episode.views[camera]
    for frame in frames:
        ext = obs_extension(frame, head.raw_format)
        if frame.data is not None and frame.format != "raw":
            yield ext, frame.data
        else:
            assert frame.pixels is not None
            yield ext, encode(frame.pixels, head.raw_format, head.jpeg_quality)


def _image_topic(ep: Episode, pipeline: Pipeline) -> str | None:
    for name in ("image_topic", "topic"):
        value = ep.meta.get(name)
        if isinstance(value, str):
            return value
    return pipeline.source.image_topic


def encode(rgb: np.ndarray, fmt: str, quality: int) -> bytes:
    """uint8 (H, W, 3) RGB -> JPEG or PNG bytes (fixed parameters: same pixels, same bytes)."""
    import cv2

    bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    if fmt == "jpeg":
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    else:
        ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])
    if not ok:
        raise RelabelError(f"cannot encode a {rgb.shape} image as {fmt}")
    return buf.tobytes()


def jsonable(value: Any) -> Any:
    """``value`` as plain JSON types (numpy scalars and arrays included; others by str())."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return str(value)
    if value is None or isinstance(value, str | int | float | bool):
        return value
    return str(value)
