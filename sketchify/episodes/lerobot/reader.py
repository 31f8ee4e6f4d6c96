"""DatasetReader: a dataset's episodes in index order, read ahead of the caller."""

from __future__ import annotations

import logging
import weakref
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from sketchify.episodes.errors import RecordingError
from sketchify.episodes.lerobot.choice import choose, feature_names
from sketchify.episodes.lerobot.errors import EpisodeFailure
from sketchify.episodes.lerobot.jpeg import JpegEncoder
from sketchify.episodes.lerobot.metadata import (
    KEY_COLUMN,
    STAMP_COLUMN,
    VIDEO_COLUMNS,
    EpisodeEntry,
    LeRobotDataset,
)
from sketchify.episodes.lerobot.readahead import read_ahead
from sketchify.episodes.lerobot.rows import Tables, episode_rows
from sketchify.episodes.lerobot.video import VideoFrames, match_frames, spare_rows
from sketchify.episodes.model import Episode, Frame, safe_id
from sketchify.pipeline import Pipeline, camera_name

log = logging.getLogger("sketchify.episodes")


def _jpeg_bytes(item: Episode | EpisodeFailure) -> int:
    if not isinstance(item, Episode):
        return 0
    views = item.views.values() if item.views else [item.frames]
    return sum(len(f.data or b"") for frames in views for f in frames)


class DatasetReader:
    """Reads a dataset's episodes in index order, keeping the current video file open."""

    # Episodes read ahead of the caller: relabel's batch of goals (8), within a memory bound.
    AHEAD_EPISODES = 8
    AHEAD_BYTES = 256 << 20

    def __init__(self, root: Path, pipeline: Pipeline) -> None:
        self.ds = LeRobotDataset(root)
        self.pipeline = pipeline
        self.choice = choose(self.ds, pipeline)
        if self.choice.camera_error is not None:
            raise self.choice.camera_error
        if self.choice.action_error is not None:
            raise self.choice.action_error
        cols = ["timestamp", "episode_index", "frame_index", "task_index", STAMP_COLUMN, self.choice.action]
        if self.choice.state:
            cols.append(self.choice.state)
        self.cameras = self.choice.cameras or (self.choice.camera or "",)
        cols += [k for k in self.cameras if self.ds.features[k].get("dtype") == "image"]
        self.tables = Tables([c for c in cols if c])
        self._videos: dict[str, VideoFrames] = {}  # per camera key: the file being read
        self._jpeg = JpegEncoder(pipeline.output.jpeg_quality)
        self._reads: weakref.WeakSet[Iterator[Any]] = weakref.WeakSet()
        self.base_id = safe_id(root.resolve().name)

    def close_video(self, camera: str | None = None) -> None:
        """Close ``camera``'s open video file (None: every camera's)."""
        for key in [camera] if camera is not None else list(self._videos):
            video = self._videos.pop(key, None)
            if video is not None:
                video.close()

    def close(self) -> None:
        for episodes in list(self._reads):  # their helpers use the video and the encoder
            episodes.close()
        self.close_video()
        self._jpeg.close()

    def __enter__(self) -> DatasetReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __iter__(self) -> Iterator[Episode | EpisodeFailure]:
        return self.read(None)

    def read(self, select: tuple[int, int] | None) -> Iterator[Episode | EpisodeFailure]:
        """The episodes (a [start, stop) slice of the metadata's), a failure for each bad one.

        They are read on a helper thread, a few episodes ahead of the caller, so that decoding
        goes on while the caller works on what it was given (relabel writes its shard).
        """
        chosen = self.ds.episodes if select is None else self.ds.episodes[select[0] : select[1]]
        episodes = read_ahead(self._read_one, chosen, self.AHEAD_EPISODES, self.AHEAD_BYTES, _jpeg_bytes)
        self._reads.add(episodes)
        yield from episodes

    def _read_one(self, ep: EpisodeEntry) -> Episode | EpisodeFailure:
        try:
            return self.episode(ep)
        except EpisodeFailure as err:  # reported against the dataset, naming the file
            where = Path(err.path)
            rel = where.relative_to(self.ds.root) if where.is_relative_to(self.ds.root) else where
            return EpisodeFailure(self.ds.root, f"{rel}: {err.reason}", episode=self.episode_id(ep))

    def episode_id(self, ep: EpisodeEntry) -> str:
        key = ep.extra.get(KEY_COLUMN)
        return key if isinstance(key, str) and key else f"{self.base_id}_{ep.index:06d}"

    def episode(self, ep: EpisodeEntry) -> Episode:
        ds, choice = self.ds, self.choice
        rows = episode_rows(ds, ep, choice, self.tables)
        assert choice.camera is not None and choice.action is not None
        per_camera = {key: self._camera_frames(ep, key, rows.timestamps) for key in self.cameras}
        frames = per_camera[choice.camera]
        # A camera whose video is a frame or two short cuts every camera's frames there.
        n = min(len(f) for f in per_camera.values())
        dropped = len(rows.timestamps) - n
        if dropped:  # a video a frame or two short: its last rows go, as rows without an action do
            log.warning(
                "%s: episode %d: its last %d of %d rows have no video frame (video shorter than the episode): dropped",
                self.ds.root, ep.index, dropped, len(rows.timestamps),
            )  # fmt: skip
            rows = rows.head(n)
            frames = frames[:n]
        instruction = self.pipeline.language.text
        if instruction is None:
            instruction = ep.tasks[0] if ep.tasks else ds.tasks.get(rows.task_index) if rows.task_index is not None else None
        meta = {
            "recording": str(ds.root),
            "format": "lerobot",
            "codebase_version": ds.version,
            "episode_index": ep.index,
            "image_topic": choice.camera,
            "action_topic": choice.action,
            "state_topic": choice.state,
            "fps": ds.fps,
            "tasks": list(ep.tasks),
            "dropped_frames": dropped,
            "dropped_no_frame": dropped,
        }
        views: dict[str, tuple[Frame, ...]] = {}
        if choice.cameras:  # several cameras, each by its camera name
            names = {camera_name(key): key for key in choice.cameras}
            views = {name: tuple(per_camera[key][:n]) for name, key in names.items()}
            frames = views[camera_name(choice.camera)]  # the same tuple: Episode checks it is
            meta["image_topics"] = list(choice.cameras)
            meta["camera_topics"] = names
        dim = rows.actions.shape[1]
        return Episode(
            id=self.episode_id(ep),
            source=(str(ds.root),),
            stamps_ns=rows.stamps_ns,
            frames=tuple(frames),
            actions=np.ascontiguousarray(rows.actions),
            action_names=feature_names(ds, choice.action, dim, "a"),
            state=None if rows.state is None else np.ascontiguousarray(rows.state),
            state_names=() if rows.state is None else feature_names(ds, choice.state or "", rows.state.shape[1], "s"),
            instruction=instruction,
            meta=meta,
            views=views,
            goal_camera=camera_name(choice.camera) if views else None,
        )

    def _camera_frames(self, ep: EpisodeEntry, camera: str, ts: np.ndarray) -> list[Frame]:
        if self.ds.features[camera].get("dtype") == "image":
            return self._image_frames(ep, camera)
        return self._video_frames(ep, camera, ts)

    def _video_frames(self, ep: EpisodeEntry, camera: str, ts: np.ndarray) -> list[Frame]:
        span = ep.videos.get(camera)
        if span is None:
            cols = ", ".join(f"videos/{camera}/{c}" for c in VIDEO_COLUMNS)
            raise EpisodeFailure(self.ds.root / "meta" / "episodes", f"episode {ep.index}: no {cols}")
        if not span.path.is_file():
            raise EpisodeFailure(span.path, f"episode {ep.index}: video missing (expected from the video_path template)")
        video = self._videos.get(camera)
        if video is None or video.path != span.path:
            self.close_video(camera)
            video = self._videos[camera] = VideoFrames(span.path)
        frame_s, half = 1.0 / self.ds.fps, 0.5 / self.ds.fps
        # A row's frame is the one nearest from_timestamp + timestamp, within half a frame (as
        # LeRobot asks for it). A stream that starts late (B-frame delay without an edit list)
        # moves every frame by its start time, unless the rows already count from there.
        shift = video.origin if span.first_s + ts[0] + half < video.origin else 0.0
        targets = shift + span.from_s + ts
        stop = None
        if span.to_s is not None:
            # to_timestamp is the segment's end (LeRobot) or its last frame's time (other
            # writers): a frame of margin past it takes both; the next segment's first frame
            # is left to it, and a row past to_timestamp still gets its frame if one is there.
            stop = max(shift + span.to_s + frame_s, targets[-1]) + half
            if span.next_s is not None:
                stop = min(stop, shift + span.next_s - half)
        # our exporter pads smaller frames onto the dataset's canvas and records each size
        h = ep.extra.get(f"sketchify/{camera}/height") or ep.extra.get("sketchify/height")
        w = ep.extra.get(f"sketchify/{camera}/width") or ep.extra.get("sketchify/width")
        crop = (int(h), int(w)) if h and w else None
        decoded = video.span(float(targets[0]), stop, half, lambda f: self._jpeg.submit(f, crop))
        if stop is None:  # v2.1: one episode per file
            self.close_video(camera)
        picked = match_frames(decoded, targets, half, span.path, ep.index, spare_rows(len(ts)))
        return [Frame(format="jpeg", data=job.result()) for job in picked]

    def _image_frames(self, ep: EpisodeEntry, camera: str) -> list[Frame]:
        """``image`` features: PNG / JPEG bytes in the parquet (raw bytes, or HF datasets'
        ``{bytes, path}`` struct, a path alone read relative to the dataset root), untouched."""
        from sketchify.episodes.images import sniff_format

        table, names = self.tables.table(ep.data_path)
        if camera not in names:
            raise EpisodeFailure(ep.data_path, f"episode {ep.index}: parquet without declared column {camera}")
        mask = np.asarray(table.column("episode_index").to_numpy(zero_copy_only=False)) == ep.index
        rows = table.filter(mask)
        if "frame_index" in names:  # in the rows' order (episode_rows sorts them so too)
            rows = rows.take(np.argsort(rows.column("frame_index").to_numpy(zero_copy_only=False), kind="stable"))
        frames = []
        for cell in rows.column(camera).to_pylist():
            data = self._image_bytes(ep, camera, cell)
            fmt = sniff_format(data)
            if fmt is None:
                raise EpisodeFailure(ep.data_path, f"episode {ep.index}: {camera} bytes are neither JPEG nor PNG")
            frames.append(Frame(format=fmt, data=data))
        return frames

    def _image_bytes(self, ep: EpisodeEntry, camera: str, cell: Any) -> bytes:
        data = cell.get("bytes") if isinstance(cell, dict) else cell
        if isinstance(data, bytes | bytearray) and data:
            return bytes(data)
        where = cell.get("path") if isinstance(cell, dict) else None
        if isinstance(where, str) and where:
            path = Path(where) if Path(where).is_absolute() else self.ds.root / where
            try:
                return path.read_bytes()
            except OSError as err:
                raise EpisodeFailure(path, f"episode {ep.index}: {camera} image: {err.strerror or err}") from None
        raise EpisodeFailure(ep.data_path, f"episode {ep.index}: {camera} has no image bytes")


def iter_dataset(
    root: Path, pipeline: Pipeline, select: tuple[int, int] | None = None
) -> Iterator[Episode | EpisodeFailure]:
    """The dataset's episodes in index order (``select``: a slice of them), or a failure in
    place of each bad one."""
    with DatasetReader(root, pipeline) as reader:
        yield from reader.read(select)


def read_dataset(root: Path, pipeline: Pipeline) -> tuple[list[Episode], list[RecordingError]]:
    """Every readable episode of the dataset, and one failure per episode that is not."""
    episodes: list[Episode] = []
    failures: list[RecordingError] = []
    for item in iter_dataset(root, pipeline):
        (failures if isinstance(item, RecordingError) else episodes).append(item)
    return episodes, failures
