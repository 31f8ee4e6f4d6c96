"""Sketch-goal shards -> a LeRobot v3.0 dataset, written with pyarrow and PyAV (no ``lerobot``).

Layout (LeRobot's v3.0 description; docs/lerobot.md has the details and the choices):

* ``data/chunk-CCC/file-FFF.parquet``: per frame ``action``, ``observation.state`` (when the
  shards have state), ``timestamp`` (= frame_index / fps, as LeRobot's video decoding expects),
  ``frame_index``, ``episode_index``, ``index``, ``task_index`` and ``sketchify.stamp_ns`` (the
  original int64 stamps, so a round trip gives them back exactly).
* ``videos/<key>/chunk-CCC/file-FFF.mp4`` for ``observation.images.<camera>`` (the frames),
  ``observation.images.goal_image`` (the raw hindsight goal) and ``observation.images.goal_sketch``
  (the goal as the policy sees it: the output of A). The two goal keys repeat the episode's one
  goal picture on every frame, so any LeRobot policy can name them as ordinary camera features.
* ``meta/info.json``, ``meta/episodes/chunk-CCC/file-FFF.parquet`` (index ranges, video spans,
  per-episode ``stats/*``, and ``sketchify/*`` columns: sample key, goal kind and frame),
  ``meta/tasks.parquet``, ``meta/stats.json``.

Files roll over as LeRobot's writer does: a data (or episode-metadata) file takes episodes until
``data_files_size_in_mb`` would be passed, a video file until it holds ``video_files_size_in_mb``;
``file_index`` counts up and, every ``chunks_size`` files, ``chunk_index``. The dataset is built
in ``DEST.partial`` and renamed to ``DEST`` when complete.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sketchify import __version__
from sketchify.atomic import fsync_dir
from sketchify.export import stats as st
from sketchify.export.errors import ExportError
from sketchify.export.video import CODECS, PIX_FMT, VideoFile

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
GOAL_IMAGE = "observation.images.goal_image"
GOAL_SKETCH = "observation.images.goal_sketch"
# ``--goal``: which goal video keys are written (a sketch-only policy needs no goal image).
GOAL_KEYS = {"both": (GOAL_IMAGE, GOAL_SKETCH), "sketch": (GOAL_SKETCH,), "image": (GOAL_IMAGE,)}
STAMP = "sketchify.stamp_ns"
MB = 1024 * 1024


@dataclass(frozen=True)
class ExportConfig:
    """What ``sketchify export lerobot`` was asked to do (echoed into info.json)."""

    shards: str
    dest: str
    fps: int | None = None  # None: from the shards' stamps (median frame interval)
    vcodec: str = "h264"
    camera_key: str = "observation.images.top"
    robot_type: str | None = None
    chunks_size: int = 1000
    data_files_size_in_mb: float = 100
    video_files_size_in_mb: float = 200
    overwrite: bool = False
    progress: bool = True
    goal: str = "both"  # "sketch" | "image" | "both": the goal video keys written

    def __post_init__(self) -> None:
        if self.goal not in GOAL_KEYS:
            raise ExportError(f"goal {self.goal!r}: must be one of {', '.join(GOAL_KEYS)}")
        if self.vcodec not in CODECS:
            raise ExportError(f"vcodec {self.vcodec!r}: must be one of {', '.join(CODECS)}")
        if self.fps is not None and self.fps < 1:
            raise ExportError(f"fps {self.fps}: must be a positive integer")
        if not self.camera_key or self.camera_key in (GOAL_IMAGE, GOAL_SKETCH):
            raise ExportError(f"camera key {self.camera_key!r}: must be set and differ from the goal keys")
        for name in ("chunks_size", "data_files_size_in_mb", "video_files_size_in_mb"):
            if getattr(self, name) <= 0:
                raise ExportError(f"{name} = {getattr(self, name)}: must be positive")


@dataclass(frozen=True)
class ExportSummary:
    episodes: int
    frames: int
    tasks: int
    dest: str

    def line(self) -> str:
        return f"{self.dest}: {self.episodes} episodes, {self.frames} frames, {self.tasks} tasks (LeRobot {CODEBASE_VERSION})"


def _location(index: int, chunks_size: int) -> dict[str, int]:
    return {"chunk_index": index // chunks_size, "file_index": index % chunks_size}


@dataclass
class _Episode:
    """One shard sample, decoded: what every file of the dataset needs from it."""

    key: str
    frames: list[np.ndarray]  # uint8 (H, W, 3) RGB, of the camera that made the goal
    cameras: dict[str, list[np.ndarray]]  # video key -> its frames (the one camera: frames)
    goal_key: str  # the video key of the camera that made the goal
    sizes: dict[str, tuple[int, int]]  # video key -> (H, W) of its frames before padding
    goal_image: np.ndarray
    goal_sketch: np.ndarray
    actions: np.ndarray  # float32 (T, A)
    state: np.ndarray | None  # float32 (T, S)
    stamps_ns: np.ndarray  # int64 (T,)
    instruction: str
    meta: dict[str, Any]
    size: tuple[int, int]  # (H, W) of the frames before padding to the dataset's canvas


def _rgb(data: bytes, what: str) -> np.ndarray:
    from sketchify.episodes.images import decode_compressed

    try:
        return decode_compressed(data)
    except Exception as err:
        raise ExportError(f"{what}: undecodable image: {err}") from None


def canvas_size(shards: str) -> tuple[tuple[int, int], int]:
    """(H, W) every picture is padded to: the largest frame of any sample, rounded up to even
    (a LeRobot feature has one shape; yuv420p needs even sizes), read from the samples' meta;
    and the number of samples."""
    from sketchify.shards import open_shards

    h = w = n = 0
    for sample in open_shards(shards):
        n += 1
        for image in sample.meta.get("cameras") or [sample.meta.get("image") or {}]:
            if image.get("height") and image.get("width"):
                h, w = max(h, int(image["height"])), max(w, int(image["width"]))
            else:
                fh, fw = _rgb(sample.obs[0][1], f"{shards}: sample {sample.key}").shape[:2]
                h, w = max(h, fh), max(w, fw)
    return (h + h % 2, w + w % 2), n


def camera_key(camera: str) -> str:
    """The video key of a camera of a several-camera sample: ``observation.images.<camera>``."""
    return f"observation.images.{camera}"


def pad(rgb: np.ndarray, canvas: tuple[int, int]) -> np.ndarray:
    """``rgb`` in the top-left corner of a black canvas (the reader crops it back)."""
    h, w = rgb.shape[:2]
    if (h, w) == canvas:
        return rgb
    if h > canvas[0] or w > canvas[1]:
        raise ExportError(f"a {w}x{h} picture does not fit the {canvas[1]}x{canvas[0]} canvas")
    out = np.zeros((*canvas, 3), np.uint8)
    out[:h, :w] = rgb
    return out


def _camera_pictures(where: str, obs: tuple[tuple[str, bytes], ...]) -> list[np.ndarray]:
    frames = [_rgb(data, where) for _, data in obs]
    if any(f.shape[:2] != frames[0].shape[:2] for f in frames):
        raise ExportError(f"{where}: frames of more than one size")
    return frames


def _episodes(shards: str, canvas: tuple[int, int], camera_key_: str) -> Iterator[_Episode]:
    from sketchify.shards import open_shards

    for sample in open_shards(shards):
        where = f"{shards}: sample {sample.key}"
        views = {camera_key(c): v for c, v in sample.views.items()} if sample.views else {camera_key_: sample.obs}
        cameras = {k: _camera_pictures(f"{where} {k}", v) for k, v in views.items()}
        goal_key = camera_key(sample.goal_camera) if sample.views and sample.goal_camera else camera_key_
        size = cameras[goal_key][0].shape[:2]
        sizes = {k: (int(v[0].shape[0]), int(v[0].shape[1])) for k, v in cameras.items()}
        padded = {k: [pad(f, canvas) for f in v] for k, v in cameras.items()}
        sketch = _rgb(sample.sketch, where + " sketch")
        yield _Episode(
            key=sample.key,
            frames=padded[goal_key],
            cameras=padded,
            goal_key=goal_key,
            sizes=sizes,
            goal_image=pad(_rgb(sample.goal, where + " goal"), canvas),
            goal_sketch=pad(sketch, canvas),
            actions=np.asarray(sample.actions, np.float32),
            state=None if sample.state is None else np.asarray(sample.state, np.float32),
            stamps_ns=np.asarray(sample.timestamps, np.int64),
            instruction=sample.meta.get("instruction") or "",
            meta=sample.meta,
            size=(int(size[0]), int(size[1])),
        )


def infer_fps(stamps: np.ndarray) -> int:
    """The integer frame rate nearest the median frame interval (1 for a single frame)."""
    if stamps.size < 2:
        return 1
    step = float(np.median(np.diff(stamps)))
    return max(1, round(1e9 / step)) if step > 0 else 1


class _Writer:
    """Accumulates episodes into the dataset's files, rolling them over at LeRobot's limits."""

    def __init__(self, root: Path, config: ExportConfig, first: _Episode, fps: int) -> None:
        self.root, self.config, self.fps = root, config, fps
        self.codec = CODECS[config.vcodec]
        self.has_state = first.state is not None
        self.action_dim = first.actions.shape[1]
        self.state_dim = first.state.shape[1] if first.state is not None else 0
        self.action_names = list(first.meta.get("action_names") or [f"a{i}" for i in range(self.action_dim)])
        self.state_names = list(first.meta.get("state_names") or [f"s{i}" for i in range(self.state_dim)])
        self.goal_keys = GOAL_KEYS[config.goal]
        self.camera_keys = list(first.cameras)
        clash = [k for k in self.camera_keys if k in (GOAL_IMAGE, GOAL_SKETCH)]
        if clash:
            raise ExportError(f"{config.shards}: a camera's video key {clash[0]} is a goal key")
        self.goal_camera_key = first.goal_key
        self.shapes = {k: v[0].shape for k, v in first.cameras.items()}
        self.shapes.update({key: _goal_picture(first, key).shape for key in self.goal_keys})
        self.videos: dict[str, VideoFile] = {}
        self.video_files = dict.fromkeys(self.shapes, 0)
        self.data_file, self.data_rows, self.data_bytes = 0, [], 0
        self.episode_rows: list[dict[str, Any]] = []
        self.episode_stats: list[dict[str, dict[str, np.ndarray]]] = []
        self.tasks: dict[str, int] = {}
        self.frames = 0

    # -- per episode ----------------------------------------------------------------------------

    def add(self, ep: _Episode, index: int) -> None:
        self._check(ep)
        n = len(ep.frames)
        task = self.tasks.setdefault(ep.instruction, len(self.tasks))
        cols = self._columns(ep, index, task)
        row: dict[str, Any] = {"episode_index": index, "tasks": [ep.instruction], "length": n}
        row.update(self._add_data(cols))
        row["dataset_from_index"], row["dataset_to_index"] = self.frames, self.frames + n
        for key, frames in self._pictures(ep).items():
            row.update(self._add_video(key, frames))
        ep_stats = {k: st.vector_stats(v.reshape(n, -1)) for k, v in cols.items()}
        for key, frames in ep.cameras.items():
            ep_stats[key] = st.image_stats(frames)
        for key in self.goal_keys:
            ep_stats[key] = st.image_stats([_goal_picture(ep, key)], repeated=n)
        for feature, values in sorted(ep_stats.items()):
            for name, value in values.items():
                row[f"stats/{feature}/{name}"] = np.asarray(value).tolist()  # (3, 1, 1) for cameras
        goal = ep.meta.get("goal") or {}
        row["sketchify/key"] = ep.key
        row["sketchify/goal_kind"] = str(goal.get("kind") or "")
        row["sketchify/goal_index"] = int(goal.get("index", n - 1))
        row["sketchify/height"], row["sketchify/width"] = ep.size
        if len(ep.cameras) > 1:  # each camera's own size, which our reader crops back to
            for key, (h, w) in ep.sizes.items():
                row[f"sketchify/{key}/height"], row[f"sketchify/{key}/width"] = h, w
        self.episode_rows.append(row)
        self.episode_stats.append(ep_stats)
        self.frames += n

    def _check(self, ep: _Episode) -> None:
        where = f"{self.config.shards}: sample {ep.key}"
        if ep.actions.shape[1] != self.action_dim:
            raise ExportError(f"{where}: {ep.actions.shape[1]} action dims, the first sample has {self.action_dim}")
        if (ep.state is not None) != self.has_state or (ep.state is not None and ep.state.shape[1] != self.state_dim):
            raise ExportError(f"{where}: state differs from the first sample's (a LeRobot feature has one shape)")
        if list(ep.cameras) != self.camera_keys:
            raise ExportError(f"{where}: cameras {', '.join(ep.cameras)}, the first sample's are {', '.join(self.camera_keys)}")
        for key, pics in (*ep.cameras.items(), *((k, [_goal_picture(ep, k)]) for k in self.goal_keys)):
            bad = next((p.shape for p in pics if p.shape != self.shapes[key]), None)
            if bad is not None:
                raise ExportError(f"{where}: {key} image of {bad}, the first sample's is {self.shapes[key]}")

    def _columns(self, ep: _Episode, index: int, task: int) -> dict[str, np.ndarray]:
        n = len(ep.frames)
        cols = {"action": ep.actions}
        if ep.state is not None:
            cols["observation.state"] = ep.state
        cols.update({
            "timestamp": (np.arange(n) / self.fps).astype(np.float32),
            "frame_index": np.arange(n, dtype=np.int64),
            "episode_index": np.full(n, index, np.int64),
            "index": np.arange(self.frames, self.frames + n, dtype=np.int64),
            "task_index": np.full(n, task, np.int64),
            STAMP: ep.stamps_ns.astype(np.int64),
        })  # fmt: skip
        return cols

    def _pictures(self, ep: _Episode) -> dict[str, list[np.ndarray]]:
        n = len(ep.frames)
        return {**ep.cameras, **{k: [_goal_picture(ep, k)] * n for k in self.goal_keys}}

    def _add_data(self, cols: dict[str, np.ndarray]) -> dict[str, int]:
        size = sum(v.nbytes for v in cols.values())
        if self.data_rows and self.data_bytes + size > self.config.data_files_size_in_mb * MB:
            self._flush_data()
            self.data_file += 1
        self.data_rows.append(cols)
        self.data_bytes += size
        loc = _location(self.data_file, self.config.chunks_size)
        return {"data/chunk_index": loc["chunk_index"], "data/file_index": loc["file_index"]}

    def _flush_data(self) -> None:
        if not self.data_rows:
            return
        path = self.root / DATA_PATH.format(**_location(self.data_file, self.config.chunks_size))
        merged = {k: np.concatenate([c[k] for c in self.data_rows]) for k in self.data_rows[0]}
        _write_parquet(path, _table(merged))
        self.data_rows, self.data_bytes = [], 0

    def _add_video(self, key: str, frames: list[np.ndarray]) -> dict[str, Any]:
        video = self.videos.get(key)
        if video is not None and video.bytes_written() >= self.config.video_files_size_in_mb * MB:
            video.close()
            video = None
            self.video_files[key] += 1
        loc = _location(self.video_files[key], self.config.chunks_size)
        if video is None:
            h, w = frames[0].shape[:2]
            path = self.root / VIDEO_PATH.format(video_key=key, **loc)
            video = self.videos[key] = VideoFile(path, self.codec, self.fps, w, h)
        start, end = video.add(frames)
        p = f"videos/{key}/"
        return {p + "chunk_index": loc["chunk_index"], p + "file_index": loc["file_index"],
                p + "from_timestamp": start, p + "to_timestamp": end}  # fmt: skip

    # -- at the end -----------------------------------------------------------------------------

    def finish(self) -> dict[str, Any]:
        self._flush_data()
        for video in self.videos.values():
            video.close()
        self._write_episodes()
        self._write_tasks()
        features = self._features()
        stats = {k: st.to_json(st.aggregate([s[k] for s in self.episode_stats])) for k in sorted(features)}
        _write_json(self.root / "meta" / "stats.json", stats)
        info = self._info(features)
        _write_json(self.root / "meta" / "info.json", info)
        return info

    def _write_episodes(self) -> None:
        limit, file_index, group, size = self.config.data_files_size_in_mb * MB, 0, [], 0
        for row in self.episode_rows:
            row_size = len(json.dumps(row))
            if group and size + row_size > limit:
                self._episode_file(group, file_index)
                file_index, group, size = file_index + 1, [], 0
            group.append(row)
            size += row_size
        self._episode_file(group, file_index)

    def _episode_file(self, rows: list[dict[str, Any]], file_index: int) -> None:
        import pyarrow as pa

        loc = _location(file_index, self.config.chunks_size)
        rows = [{**r, "meta/episodes/chunk_index": loc["chunk_index"], "meta/episodes/file_index": loc["file_index"]} for r in rows]
        _write_parquet(self.root / EPISODES_PATH.format(**loc), pa.Table.from_pylist(rows))

    def _write_tasks(self) -> None:
        import pyarrow as pa

        ordered = sorted(self.tasks.items(), key=lambda kv: kv[1])
        table = pa.table({"task_index": pa.array([i for _, i in ordered], pa.int64()),
                          "task": pa.array([t for t, _ in ordered], pa.string())})  # fmt: skip
        # LeRobot keeps the task strings as the pandas index: say so, for pandas.read_parquet.
        pandas_meta = {
            "index_columns": ["task"],
            "column_indexes": [],
            "columns": [
                {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
                {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
            ],
            "creator": {"library": "pyarrow", "version": "sketchify"},
            "pandas_version": "2.2.0",
        }
        table = table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})
        _write_parquet(self.root / "meta" / "tasks.parquet", table)

    def _features(self) -> dict[str, Any]:
        feats: dict[str, Any] = {}
        for key, shape in self.shapes.items():
            h, w, c = shape
            feats[key] = {
                "dtype": "video",
                "shape": [h, w, c],
                "names": ["height", "width", "channels"],
                "info": {"video.height": h, "video.width": w, "video.codec": self.config.vcodec,
                         "video.pix_fmt": PIX_FMT, "video.is_depth_map": False, "video.fps": self.fps,
                         "video.channels": c, "has_audio": False},
            }  # fmt: skip
        feats["action"] = {"dtype": "float32", "shape": [self.action_dim], "names": self.action_names}
        if self.has_state:
            feats["observation.state"] = {"dtype": "float32", "shape": [self.state_dim], "names": self.state_names}
        feats["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
        for name in ("frame_index", "episode_index", "index", "task_index", STAMP):
            feats[name] = {"dtype": "int64", "shape": [1], "names": None}
        return feats

    def _export_echo(self) -> dict[str, Any]:
        """The export config as info.json echoes it; with several cameras, ``camera_key`` is the
        goal camera's video key (what our reader picks by default) and ``camera_keys`` all."""
        echo = {k: v for k, v in asdict(self.config).items() if k not in ("dest", "progress", "overwrite")}
        if len(self.camera_keys) > 1:
            echo["camera_key"] = self.goal_camera_key
            echo["camera_keys"] = self.camera_keys
        return echo

    def _info(self, features: dict[str, Any]) -> dict[str, Any]:
        cfg = self.config
        n = len(self.episode_rows)
        return {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": cfg.robot_type,
            "total_episodes": n,
            "total_frames": self.frames,
            "total_tasks": len(self.tasks),
            "chunks_size": cfg.chunks_size,
            "data_files_size_in_mb": cfg.data_files_size_in_mb,
            "video_files_size_in_mb": cfg.video_files_size_in_mb,
            "fps": self.fps,
            "splits": {"train": f"0:{n}"},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH,
            "features": features,
            "sketchify": {
                "tool": f"sketchify {__version__}",
                "export": self._export_echo(),
                "goal_keys": {k.removeprefix("observation.images."): k for k in self.goal_keys},
            },
        }


def _goal_picture(ep: _Episode, key: str) -> np.ndarray:
    return ep.goal_image if key == GOAL_IMAGE else ep.goal_sketch


def _table(cols: dict[str, np.ndarray]) -> Any:
    import pyarrow as pa

    out = {}
    for key, values in cols.items():
        if values.ndim == 2:
            out[key] = pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])
        else:
            out[key] = pa.array(values)
    return pa.table(out)


def _write_parquet(path: Path, table: Any) -> None:
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path, compression="snappy")


def _write_json(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")


def _fsync_tree(root: Path) -> None:
    import os

    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        with open(path, "rb") as f:
            os.fsync(f.fileno())
    for d in sorted({p.parent for p in root.rglob("*")} | {root}):
        fsync_dir(d)


def _prepare_dest(config: ExportConfig) -> tuple[Path, Path]:
    dest = Path(config.dest)
    if dest.exists() and not config.overwrite and (not dest.is_dir() or any(dest.iterdir())):
        raise ExportError(f"{dest}: exists and is not empty; choose another DEST or pass --overwrite")
    partial = dest.with_name(dest.name + ".partial")
    if partial.exists():
        shutil.rmtree(partial)  # a killed earlier export: nothing in it is trusted
    partial.mkdir(parents=True)
    return dest, partial


def export_lerobot(config: ExportConfig) -> ExportSummary:
    """Write ``config.shards`` as a LeRobot v3.0 dataset at ``config.dest``."""
    canvas, total = canvas_size(config.shards)
    episodes = _episodes(config.shards, canvas, config.camera_key)
    first = next(episodes, None)
    if first is None:
        raise ExportError(f"{config.shards}: no samples to export")
    dest, partial = _prepare_dest(config)
    bar = _progress(config, total)
    try:
        fps = config.fps or infer_fps(first.stamps_ns)
        writer = _Writer(partial, config, first, fps)
        for index, ep in enumerate(_chain(first, episodes)):
            writer.add(ep, index)
            if bar is not None:
                bar.update(1)
        info = writer.finish()
        _fsync_tree(partial)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    finally:
        if bar is not None:
            bar.close()
    if dest.exists():
        shutil.rmtree(dest) if dest.is_dir() else dest.unlink()
    partial.rename(dest)
    fsync_dir(dest.parent)
    return ExportSummary(info["total_episodes"], info["total_frames"], info["total_tasks"], str(dest))


def _chain(first: _Episode, rest: Iterator[_Episode]) -> Iterator[_Episode]:
    yield first
    yield from rest


def _progress(config: ExportConfig, total: int) -> Any:
    if not config.progress:
        return None
    from sketchify.progress import bar

    return bar(total, "export lerobot", "ep")
