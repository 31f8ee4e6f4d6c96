"""LeRobot datasets (v3.0 and v2.1) -> Episodes: a dataset root is one recording of many episodes.

A folder is a LeRobot dataset when ``meta/info.json`` holds a ``codebase_version``. Everything is
found through the metadata, never through file names (a v3.0 data or video file holds several
episodes back to back):

* **v3.0**: ``meta/episodes/**/*.parquet`` (one row per episode: ``length``, ``tasks``,
  ``data/chunk_index``, ``data/file_index``, ``dataset_from_index`` / ``dataset_to_index`` and per
  camera ``videos/<key>/chunk_index``, ``file_index``, ``from_timestamp``, ``to_timestamp``),
  ``meta/tasks.parquet``; file paths from the ``data_path`` / ``video_path`` templates.
* **v2.1**: ``meta/episodes.jsonl`` and ``meta/tasks.jsonl``, one data and one video file per
  episode, paths from the same templates with ``episode_chunk`` / ``episode_index``.

Reading an episode: its parquet rows (``timestamp``, the action feature, ``observation.state``),
then its camera's frames, decoded with PyAV from a seek to the episode's segment (episodes that
follow each other in one file are decoded on without seeking again). Each row is matched to the
frame nearest ``from_timestamp + timestamp``, within half a frame; a row without a frame means the
video is shorter than the episode. Frames are JPEG-encoded once, with ``output.jpeg_quality``
(libjpeg-turbo, fixed parameters: the same video gives the same bytes), from the video's own
YUV planes when JPEG's colour model fits them. Decoding, encoding and the caller's work on the
episodes it was given run on three threads.

Stamps are int nanoseconds: the ``sketchify.stamp_ns`` column when the dataset has one (written by
``sketchify export lerobot``: the original stamps), else ``timestamp`` rounded to the microsecond
(float32 seconds carry no more). A bad episode (missing or truncated video, missing columns, a
video shorter than the episode) is one failure; the dataset's other episodes are still read.
"""

from __future__ import annotations

import json
import logging
import string
import weakref
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from sketchify.episodes.errors import RecordingError
from sketchify.episodes.model import Episode, Frame, safe_id
from sketchify.pipeline import Pipeline
from sketchify.pools import usable_cores

log = logging.getLogger("sketchify.episodes")
T = TypeVar("T")
R = TypeVar("R")

INFO = Path("meta") / "info.json"
VERSIONS = ("v2.0", "v2.1", "v3.0")
CAMERA_DTYPES = ("video", "image")
STAMP_COLUMN = "sketchify.stamp_ns"  # exact int64 stamps, written by our exporter
KEY_COLUMN = "sketchify/key"  # the shard sample key, in our exporter's meta/episodes
STATE_FEATURE = "observation.state"
VIDEO_COLUMNS = ("chunk_index", "file_index", "from_timestamp", "to_timestamp")


class LeRobotTopicError(RecordingError):
    """The camera key or action feature cannot be chosen (a warning for ``inspect``)."""


def is_lerobot_root(path: Path) -> bool:
    """A folder whose ``meta/info.json`` holds a ``codebase_version``."""
    info = path / INFO
    if not path.is_dir() or not info.is_file():
        return False
    try:
        data = json.loads(info.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return True  # claims to be one; the reader reports why it cannot be read
    return isinstance(data, dict) and "codebase_version" in data


# -- metadata -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class VideoSpan:
    """Where one episode's frames of one camera are: a file and a time range inside it."""

    path: Path
    from_s: float
    to_s: float | None  # None: to the end of the file (v2.1)


@dataclass(frozen=True)
class EpisodeEntry:
    """One row of ``meta/episodes`` (v3.0) or line of ``meta/episodes.jsonl`` (v2.1)."""

    index: int
    length: int
    tasks: tuple[str, ...]
    data_path: Path
    videos: dict[str, VideoSpan]
    extra: dict[str, Any] = field(default_factory=dict)  # sketchify/* columns of our exports


def _format(root: Path, template: str, what: str, **values: Any) -> Path:
    try:
        return root / template.format(**values)
    except (KeyError, IndexError, ValueError) as err:
        fields = [f for _, f, _, _ in string.Formatter().parse(template) if f]
        raise RecordingError(
            root / INFO,
            f"{what} template {template!r} uses {', '.join(fields) or 'nothing'}; "
            f"cannot fill it with {', '.join(values)} ({err})",
        ) from None


class LeRobotDataset:
    """The metadata of one dataset root (cheap: no data or video file is opened)."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.info = self._read_info()
        self.version = str(self.info["codebase_version"])
        if self.version not in VERSIONS:
            raise RecordingError(
                root / INFO, f"codebase_version {self.version!r} not supported ({', '.join(VERSIONS)})"
            )
        self.fps = float(self.info.get("fps") or 0)
        if self.fps <= 0:
            raise RecordingError(root / INFO, f"fps {self.info.get('fps')!r}: must be positive")
        features = self.info.get("features")
        if not isinstance(features, dict) or not features:
            raise RecordingError(root / INFO, "no features")
        self.features: dict[str, dict[str, Any]] = features
        self.cameras = sorted(k for k, f in features.items() if f.get("dtype") in CAMERA_DTYPES)
        for key in ("data_path",) + (("video_path",) if self.videos else ()):
            if not isinstance(self.info.get(key), str):
                raise RecordingError(root / INFO, f"no {key} template")
        self.chunks_size = int(self.info.get("chunks_size") or 1000)
        self.tasks = self._read_tasks()
        self.episodes = self._read_episodes()

    @property
    def videos(self) -> list[str]:
        return [k for k in self.cameras if self.features[k].get("dtype") == "video"]

    @property
    def v3(self) -> bool:
        return self.version == "v3.0"

    def _read_info(self) -> dict[str, Any]:
        path = self.root / INFO
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except OSError as err:
            raise RecordingError(path, f"cannot read: {err.strerror or err}") from None
        except ValueError as err:
            raise RecordingError(path, f"not valid JSON: {err}") from None
        if not isinstance(data, dict) or "codebase_version" not in data:
            raise RecordingError(path, "no codebase_version: not LeRobot metadata")
        return data

    def _read_tasks(self) -> dict[int, str]:
        if self.v3:
            path = self.root / "meta" / "tasks.parquet"
            table = _read_parquet(path, None)
            cols = table.column_names
            index_col = "task_index" if "task_index" in cols else None
            # LeRobot writes the task strings as the pandas index ("__index_level_0__" or "task").
            text_col = next((c for c in ("task", "__index_level_0__") if c in cols), None)
            if index_col is None or text_col is None:
                raise RecordingError(path, f"needs task_index and task columns (has {', '.join(cols)})")
            ids = table.column(index_col).to_pylist()
            texts = table.column(text_col).to_pylist()
            return {int(i): str(t) for i, t in zip(ids, texts, strict=True)}
        path = self.root / "meta" / "tasks.jsonl"
        return {int(d["task_index"]): str(d["task"]) for d in _read_jsonl(path, ("task_index", "task"))}

    def _read_episodes(self) -> list[EpisodeEntry]:
        rows = self._v3_rows() if self.v3 else _read_jsonl(
            self.root / "meta" / "episodes.jsonl", ("episode_index", "length")
        )
        entries = [self._entry(row) for row in rows]
        entries.sort(key=lambda e: e.index)
        if not entries:
            raise RecordingError(self.root, "no episodes in meta/episodes")
        return entries

    def _v3_rows(self) -> list[dict[str, Any]]:
        folder = self.root / "meta" / "episodes"
        files = sorted(folder.glob("chunk-*/file-*.parquet")) or sorted(folder.rglob("*.parquet"))
        if not files:
            raise RecordingError(folder, "no episode metadata files (meta/episodes/chunk-*/file-*.parquet)")
        rows: list[dict[str, Any]] = []
        # A camera without its videos/<key>/* columns fails only the episodes read from it.
        need = ["episode_index", "length", "data/chunk_index", "data/file_index"]
        for path in files:
            table = _read_parquet(path, None)
            missing = [c for c in need if c not in table.column_names]
            if missing:
                raise RecordingError(path, f"episode metadata without column(s) {', '.join(missing)}")
            keep = [c for c in table.column_names if not c.startswith("stats/")]
            rows.extend(table.select(keep).to_pylist())
        return rows

    def _entry(self, row: dict[str, Any]) -> EpisodeEntry:
        index = int(row["episode_index"])
        tasks = row.get("tasks") or []
        tasks = (tasks,) if isinstance(tasks, str) else tuple(str(t) for t in tasks)
        videos: dict[str, VideoSpan] = {}
        if self.v3:
            data = _format(
                self.root, self.info["data_path"], "data_path",
                chunk_index=int(row["data/chunk_index"]), file_index=int(row["data/file_index"]),
            )  # fmt: skip
            for key in self.videos:
                p = f"videos/{key}/"
                if any(row.get(p + c) is None for c in VIDEO_COLUMNS):
                    continue
                path = _format(
                    self.root, self.info["video_path"], "video_path", video_key=key,
                    chunk_index=int(row[p + "chunk_index"]), file_index=int(row[p + "file_index"]),
                )  # fmt: skip
                videos[key] = VideoSpan(path, float(row[p + "from_timestamp"]), float(row[p + "to_timestamp"]))
        else:
            chunk = index // self.chunks_size
            data = _format(self.root, self.info["data_path"], "data_path", episode_chunk=chunk, episode_index=index)
            for key in self.videos:
                path = _format(
                    self.root, self.info["video_path"], "video_path",
                    episode_chunk=chunk, video_key=key, episode_index=index,
                )  # fmt: skip
                videos[key] = VideoSpan(path, 0.0, None)
        extra = {k: v for k, v in row.items() if k.startswith("sketchify/")}
        return EpisodeEntry(index, int(row["length"]), tasks, data, videos, extra)


def _read_parquet(path: Path, columns: list[str] | None) -> Any:
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not path.is_file():
        raise RecordingError(path, "no such file (expected from the dataset's metadata)")
    try:
        return pq.read_table(path, columns=columns)
    except (OSError, pa.ArrowException) as err:
        raise RecordingError(path, f"unreadable parquet: {_one_line(err)}") from None


def _read_jsonl(path: Path, need: tuple[str, ...]) -> list[dict[str, Any]]:
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise RecordingError(path, "no such file") from None
    except OSError as err:
        raise RecordingError(path, f"cannot read: {err.strerror or err}") from None
    rows = []
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except ValueError as err:
            raise RecordingError(path, f"line {n}: not JSON: {err}") from None
        missing = [k for k in need if k not in row]
        if missing:
            raise RecordingError(path, f"line {n}: no {', '.join(missing)}")
        rows.append(row)
    return rows


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split()) or type(err).__name__
    return text if len(text) <= 300 else text[:297] + "..."


# -- choosing the camera and the features -------------------------------------------------------


@dataclass(frozen=True)
class Choice:
    camera: str | None
    camera_error: LeRobotTopicError | None
    action: str | None
    action_error: LeRobotTopicError | None
    state: str | None


def choose(ds: LeRobotDataset, pipeline: Pipeline) -> Choice:
    """The camera key (``source.image_topic``) and action feature (``actions.field``)."""
    cam, cam_err = _choose_camera(ds, pipeline.source.image_topic)
    act, act_err = _choose_action(ds, pipeline.actions.field or pipeline.actions.topic)
    state = pipeline.actions.state_topic or (STATE_FEATURE if STATE_FEATURE in ds.features else None)
    if state is not None and state not in ds.features:
        raise RecordingError(ds.root, f"actions.state_topic {state} is not a feature ({_list(ds.features)})")
    return Choice(cam, cam_err, act, act_err, state)


def _list(items: Any) -> str:
    return ", ".join(sorted(items)) or "none"


def _choose_camera(ds: LeRobotDataset, want: str | None) -> tuple[str | None, LeRobotTopicError | None]:
    if want is not None:
        if want in ds.cameras:
            return want, None
        return None, LeRobotTopicError(ds.root, f"camera key {want} not in dataset (camera keys: {_list(ds.cameras)})")
    if len(ds.cameras) == 1:
        return ds.cameras[0], None
    ours = ((ds.info.get("sketchify") or {}).get("export") or {}).get("camera_key")
    if ours in ds.cameras:  # our export: the observation camera, not the goal keys beside it
        return ours, None
    if not ds.cameras:
        return None, LeRobotTopicError(ds.root, f"no camera key (features: {_list(ds.features)})")
    return None, LeRobotTopicError(
        ds.root, f"several camera keys, set source.image_topic to one of: {_list(ds.cameras)}"
    )


def _choose_action(ds: LeRobotDataset, want: str | None) -> tuple[str | None, LeRobotTopicError | None]:
    numeric = [k for k, f in ds.features.items() if f.get("dtype") not in (*CAMERA_DTYPES, "string")]
    if want is not None:
        if want in numeric:
            return want, None
        return None, LeRobotTopicError(ds.root, f"action feature {want} not in dataset (features: {_list(numeric)})")
    if "action" in numeric:
        return "action", None
    found = [k for k in numeric if "action" in k.lower()]
    if len(found) == 1:
        return found[0], None
    if not found:
        return None, LeRobotTopicError(
            ds.root, f"no action feature (none named like 'action'): set actions.field to one of: {_list(numeric)}"
        )
    return None, LeRobotTopicError(ds.root, f"several features named like 'action', set actions.field to one of: {_list(found)}")


def feature_names(ds: LeRobotDataset, key: str, dim: int, prefix: str) -> tuple[str, ...]:
    """``names`` of a feature: a list, or LeRobot's older ``{"motors": [...]}`` form."""
    names = ds.features[key].get("names")
    if isinstance(names, dict):
        names = next((v for v in names.values() if isinstance(v, list)), None)
    if isinstance(names, list) and len(names) == dim and all(isinstance(n, str) for n in names):
        return tuple(names)
    return tuple(f"{prefix}{i}" for i in range(dim))


# -- per-episode rows ---------------------------------------------------------------------------


class EpisodeFailure(RecordingError):
    """One episode of a dataset cannot be read; the others can. ``episode``: its id, once known."""

    def __init__(self, path: str | Path, reason: str, episode: str | None = None) -> None:
        super().__init__(path, reason)
        self.episode = episode


class _Tables:
    """Data parquet files, read once each (a v3.0 file holds many episodes)."""

    def __init__(self, columns: list[str]) -> None:
        self.columns = list(dict.fromkeys(c for c in columns if c))
        self._cache: dict[Path, Any] = {}

    def table(self, path: Path) -> Any:
        if path not in self._cache:
            self._cache.clear()  # episodes come in order: one file at a time in memory
            import pyarrow.parquet as pq

            if not path.is_file():
                raise EpisodeFailure(path, "no such file (expected from the data_path template)")
            try:
                schema = pq.read_schema(path)
            except Exception as err:
                raise EpisodeFailure(path, f"unreadable parquet: {_one_line(err)}") from None
            cols = [c for c in self.columns if c in schema.names]
            self._cache[path] = (_read_parquet(path, cols), set(schema.names))
        return self._cache[path]


@dataclass
class Rows:
    timestamps: np.ndarray  # float64 (T,) seconds from the episode start
    stamps_ns: np.ndarray  # int64 (T,)
    actions: np.ndarray  # float32 (T, A)
    state: np.ndarray | None  # float32 (T, S)
    task_index: int | None


def episode_rows(ds: LeRobotDataset, ep: EpisodeEntry, choice: Choice, tables: _Tables) -> Rows:
    table, names = tables.table(ep.data_path)
    need = ["timestamp", choice.action or "action"] + ([choice.state] if choice.state else [])
    if ds.v3 or "episode_index" in names:
        need.append("episode_index")
    missing = [c for c in need if c not in names]
    if missing:
        raise EpisodeFailure(ep.data_path, f"episode {ep.index}: parquet without declared column(s) {', '.join(missing)}")
    if "episode_index" in names:
        mask = np.asarray(table.column("episode_index").to_numpy(zero_copy_only=False)) == ep.index
        rows = table.filter(mask)
    else:
        rows = table
    if "frame_index" in names:
        order = np.argsort(rows.column("frame_index").to_numpy(zero_copy_only=False), kind="stable")
        rows = rows.take(order)
    if rows.num_rows != ep.length:
        raise EpisodeFailure(ep.data_path, f"episode {ep.index}: {rows.num_rows} rows, its metadata says length {ep.length}")
    ts = np.asarray(rows.column("timestamp").to_numpy(zero_copy_only=False), np.float64)
    if STAMP_COLUMN in names:
        stamps = _int_column(rows, STAMP_COLUMN)
    else:  # float32 seconds: no more than microseconds are real
        stamps = np.round(ts * 1e6).astype(np.int64) * 1000
    actions = _column(rows, choice.action or "action", ep).astype(np.float32)
    state = _column(rows, choice.state, ep).astype(np.float32) if choice.state else None
    task = None
    if "task_index" in names:
        task = int(rows.column("task_index")[0].as_py())
    return Rows(ts, stamps, actions, state, task)


def _column(rows: Any, name: str, ep: EpisodeEntry) -> np.ndarray:
    """A feature column as (T, D): fixed-size lists, lists or scalars."""
    import pyarrow as pa

    col = rows.column(name).combine_chunks()
    kind = col.type
    try:
        if pa.types.is_fixed_size_list(kind):
            arr = col.flatten().to_numpy(zero_copy_only=False).reshape(len(col), kind.list_size)
        elif pa.types.is_list(kind) or pa.types.is_large_list(kind):
            arr = np.asarray(col.to_pylist(), dtype=np.float64)
        else:
            arr = col.to_numpy(zero_copy_only=False)
        arr = np.asarray(arr, dtype=np.float64)
    except (ValueError, TypeError, pa.ArrowException) as err:
        raise EpisodeFailure(ep.data_path, f"episode {ep.index}: column {name} is not numeric: {_one_line(err)}") from None
    return arr.reshape(len(arr), -1)


def _int_column(rows: Any, name: str) -> np.ndarray:
    """An int64 column (scalars or one-element lists) without a float round trip."""
    col = rows.column(name).combine_chunks()
    if hasattr(col, "flatten") and hasattr(col.type, "value_type"):
        col = col.flatten()
    return np.asarray(col.to_numpy(zero_copy_only=False), np.int64).reshape(-1)


# -- video frames -------------------------------------------------------------------------------


class VideoFrames:
    """Decoded frames of one video file, read forward; seeks only when an episode starts
    somewhere the decoder has not reached (or has passed)."""

    # FFmpeg's frame threads decode faster only with cores to spare: on fewer than 4 the JPEG
    # thread needs the other core, and frame threading only adds work (PyAV's default: slices).
    THREAD_TYPE: str | None = "AUTO" if usable_cores() >= 4 else None

    def __init__(self, path: Path) -> None:
        import av

        self.path = path
        try:
            self.container = av.open(str(path))
            self.stream = self.container.streams.video[0]
        except (av.FFmpegError, IndexError, OSError) as err:
            raise EpisodeFailure(path, f"cannot open video: {_one_line(err)}") from None
        if self.THREAD_TYPE is not None:
            self.stream.thread_type = self.THREAD_TYPE
        # LeRobot's timestamps count from the video's first frame; a muxer that starts the
        # stream later (B-frame delay without an edit list) shifts every frame by start_time.
        start = self.stream.start_time
        self.origin = float(start * self.stream.time_base) if start and start > 0 else 0.0
        self._iter: Iterator[Any] | None = None
        self._pending: Any = None  # a frame read past the last episode's end
        self.codec = self.stream.codec_context.name

    def close(self) -> None:
        self.container.close()

    def span(self, start_s: float, end_s: float | None, half: float, convert: Any) -> list[tuple[float, Any]]:
        """(time, convert(frame)) of every frame with start - half <= time < end - half.

        Frames are converted as they are decoded: a decoded frame held back pins a decoder
        buffer, and converting a frame while it is still in cache is several times faster.
        """
        import av

        lo = start_s - half
        out: list[tuple[float, Any]] = []
        pending = self._pending
        if self._iter is None or pending is None or not lo - 2.0 <= pending[0] <= start_s + half:
            self._seek(start_s)
            pending = None
        try:
            if pending is not None and pending[0] >= lo:
                out.append((pending[0], convert(pending[1])))
            self._pending = None
            assert self._iter is not None
            for frame in self._iter:
                if frame.time is None:
                    raise EpisodeFailure(self.path, "a video frame without a timestamp (pts)")
                t = float(frame.time)
                if t < lo:
                    continue
                if end_s is not None and t >= end_s - half:
                    self._pending = (t, frame)  # the next episode's first frame
                    break
                out.append((t, convert(frame)))
        except (av.FFmpegError, OSError) as err:  # a truncated or corrupt file
            raise EpisodeFailure(self.path, f"corrupt or truncated video: {_one_line(err)}") from None
        return out

    def _seek(self, start_s: float) -> None:
        import av

        try:
            if start_s > 0:
                self.container.seek(int(start_s / self.stream.time_base), stream=self.stream, backward=True)
            else:
                self.container.seek(0, stream=self.stream)
        except (av.FFmpegError, OSError) as err:
            raise EpisodeFailure(self.path, f"cannot seek to {start_s:.3f} s: {_one_line(err)}") from None
        self._iter = iter(self.container.decode(self.stream))


def match_frames(
    frames: list[tuple[float, Any]], targets: np.ndarray, half: float, where: Path, ep: int
) -> list[Any]:
    """For each target time the nearest decoded frame, which must lie within half a frame."""
    if not frames:
        raise EpisodeFailure(where, f"episode {ep}: no video frames at {targets[0]:.3f} s or after (video shorter than the episode)")
    times = np.asarray([t for t, _ in frames])
    pos = np.clip(np.searchsorted(times, targets), 1, len(times) - 1) if len(times) > 1 else np.zeros(len(targets), int)
    if len(times) > 1:
        left = times[pos - 1]
        pos = np.where(np.abs(targets - left) <= np.abs(times[pos] - targets), pos - 1, pos)
    err = np.abs(times[pos] - targets)
    bad = np.flatnonzero(err > half + 1e-6)
    if bad.size:
        k = int(bad[0])
        raise EpisodeFailure(
            where,
            f"episode {ep}: no frame within half a frame of {targets[k]:.4f} s (row {k} of {len(targets)}; "
            f"video frames {times[0]:.3f}..{times[-1]:.3f} s): video shorter than the episode",
        )
    return [frames[int(i)][1] for i in pos]


# Planar 8-bit YCbCr formats -> whether their samples are full range (the ``yuvj`` ones).
_PLANAR_YUV = {
    "yuv420p": False, "yuv422p": False, "yuv444p": False,
    "yuvj420p": True, "yuvj422p": True, "yuvj444p": True,
}  # fmt: skip
# AVColorSpace values JPEG's (JFIF) BT.601 matrix fits: BT470BG, SMPTE170M, and unspecified,
# which swscale (PyAV's to_ndarray) also converts as BT.601.
_BT601 = (5, 6, 2)
_RANGE_FULL = 2  # AVCOL_RANGE_JPEG
# Limited range (luma 16..235, chroma 16..240) -> JFIF's full range, as swscale expands it.
_LUMA_FULL = np.clip(np.round((np.arange(256) - 16) * 255 / 219), 0, 255).astype(np.uint8)
_CHROMA_FULL = np.clip(np.round((np.arange(256) - 128) * 255 / 224 + 128), 0, 255).astype(np.uint8)


def jfif_planes(frame: Any, crop: tuple[int, int] | None) -> list[np.ndarray] | None:
    """A decoded frame's Y, Cb, Cr planes as JFIF stores them (full range, BT.601), or None when
    its pixel format or colour matrix needs a conversion through RGB.

    JPEG holds YCbCr 4:2:0 itself, so encoding the video's own planes skips two colour
    conversions (YUV -> RGB, then RGB -> YCbCr inside the encoder) and the chroma resampling.
    """
    import cv2

    full = _PLANAR_YUV.get(frame.format.name)
    space = getattr(frame, "colorspace", None)  # an older PyAV without colour tags: through RGB
    if full is None or space is None or int(space) not in _BT601:
        return None
    full = full or int(frame.color_range) == _RANGE_FULL
    h, w = crop if crop is not None else (frame.height, frame.width)
    chroma = frame.planes[1]
    sy = 1 if chroma.height == frame.height else 2  # chroma subsampling of this format
    sx = 1 if chroma.width == frame.width else 2
    out = []
    for i, plane in enumerate(frame.planes[:3]):
        rows = np.frombuffer(plane, np.uint8).reshape(plane.height, plane.line_size)
        view = rows[:h, :w] if i == 0 else rows[: -(-h // sy), : -(-w // sx)]  # (H/s, W/s)
        out.append(view if full else cv2.LUT(view, _LUMA_FULL if i == 0 else _CHROMA_FULL))
    out[0] = _whole_chroma_blocks(out[0], sy, sx)
    return out


def _whole_chroma_blocks(luma: np.ndarray, sy: int, sx: int) -> np.ndarray:
    """``luma`` as a view into rows and columns padded to whole chroma samples (edges repeated).

    libjpeg-turbo reads the luma plane to the next multiple of the chroma subsampling: given an
    odd-sized plane it reads a row past its end (other bytes every run) or a column of the row
    padding, and the JPEG bytes change with them.
    """
    h, w = luma.shape
    ph, pw = -(-h // sy) * sy, -(-w // sx) * sx
    if (ph, pw) == (h, w):
        return luma
    return np.pad(luma, ((0, ph - h), (0, pw - w)), mode="edge")[:h, :w]


class JpegEncoder:
    """Decoded frames -> JPEG bytes, deterministically (same pixels, same bytes).

    libjpeg-turbo (simplejpeg) with fixed parameters: 4:2:0 (4:2:2 / 4:4:4 for such video), the
    accurate integer DCT, the given quality. Frames in a BT.601 planar YUV format (what video
    encoders write unless told otherwise) are encoded from their own planes; others (BT.709-tagged, 10-bit, RGB ...) go
    through PyAV's conversion to RGB first. Encoding runs on one helper thread (PyAV and
    libjpeg-turbo release the GIL), overlapping the decoding of the next frames; at most
    ``AHEAD`` frames wait, so the decoder never runs far ahead holding decoded frames.
    """

    AHEAD = 8

    def __init__(self, quality: int) -> None:
        from collections import deque
        from concurrent.futures import ThreadPoolExecutor

        try:
            import simplejpeg
        except ImportError as err:
            raise RecordingError("simplejpeg", f"cannot JPEG-encode video frames: {err}") from None
        self._simplejpeg = simplejpeg
        self.quality = int(quality)
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sketchify-jpeg")
        self._waiting: deque[Any] = deque()

    def submit(self, frame: Any, crop: tuple[int, int] | None) -> Any:
        while len(self._waiting) >= self.AHEAD:
            self._waiting.popleft().result()
        job = self._pool.submit(self.encode, frame, crop)
        self._waiting.append(job)
        return job

    def encode(self, frame: Any, crop: tuple[int, int] | None) -> bytes:
        """``crop``: (height, width) of the top-left part to keep (our exporter pads smaller
        frames onto the dataset's canvas)."""
        planes = jfif_planes(frame, crop)
        if planes is not None:
            return self._simplejpeg.encode_jpeg_yuv_planes(*planes, quality=self.quality)
        rgb = frame.to_ndarray(format="rgb24")
        if crop is not None:
            rgb = rgb[: crop[0], : crop[1]]
        return self._simplejpeg.encode_jpeg(
            np.ascontiguousarray(rgb), self.quality, colorspace="RGB", colorsubsampling="420"
        )

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


# -- episodes -----------------------------------------------------------------------------------


def _jpeg_bytes(item: Episode | EpisodeFailure) -> int:
    return sum(len(f.data) for f in item.frames) if isinstance(item, Episode) else 0


def read_ahead(
    produce: Callable[[T], R], items: Sequence[T], depth: int, budget: int, size: Callable[[R], int]
) -> Iterator[R]:
    """``produce(item)`` for each item, in order, computed on one helper thread at most ``depth``
    results and ``budget`` bytes (as ``size`` counts them) ahead of the consumer.

    An exception of ``produce`` is raised to the consumer in place of its result. Closing the
    generator early stops the helper after the item it is on, before this returns.
    """
    import queue
    import threading

    results: queue.Queue[tuple[bool, Any, int] | None] = queue.Queue()
    room = threading.Condition()
    state = {"ahead": 0, "bytes": 0, "stop": False}

    def work() -> None:
        for item in items:
            with room:
                while not state["stop"] and (state["ahead"] >= depth or state["bytes"] >= budget):
                    room.wait()
                if state["stop"]:
                    return
            try:
                result = produce(item)
            except BaseException as err:  # handed to the consumer, who raises it
                results.put((False, err, 0))
                return
            n = size(result)
            with room:
                state["ahead"] += 1
                state["bytes"] += n
            results.put((True, result, n))
        results.put(None)

    helper = threading.Thread(target=work, name="sketchify-read-ahead", daemon=True)
    helper.start()
    try:
        while (got := results.get()) is not None:
            ok, value, n = got
            if not ok:
                raise value
            with room:
                state["ahead"] -= 1
                state["bytes"] -= n
                room.notify()
            yield value
    finally:
        with room:
            state["stop"] = True
            room.notify()
        helper.join()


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
        if self.ds.features[self.choice.camera or ""].get("dtype") == "image":
            cols.append(self.choice.camera)
        self.tables = _Tables([c for c in cols if c])
        self._video: VideoFrames | None = None
        self._jpeg = JpegEncoder(pipeline.output.jpeg_quality)
        self._reads: weakref.WeakSet[Iterator[Any]] = weakref.WeakSet()
        self.base_id = safe_id(root.resolve().name)

    def close_video(self) -> None:
        if self._video is not None:
            self._video.close()
            self._video = None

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
        if ds.features[choice.camera].get("dtype") == "image":
            frames = self._image_frames(ep, choice.camera)
        else:
            frames = self._video_frames(ep, choice.camera, rows.timestamps)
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
            "dropped_frames": 0,
        }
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
        )

    def _video_frames(self, ep: EpisodeEntry, camera: str, ts: np.ndarray) -> list[Frame]:
        span = ep.videos.get(camera)
        if span is None:
            cols = ", ".join(f"videos/{camera}/{c}" for c in VIDEO_COLUMNS)
            raise EpisodeFailure(self.ds.root / "meta" / "episodes", f"episode {ep.index}: no {cols}")
        if not span.path.is_file():
            raise EpisodeFailure(span.path, f"episode {ep.index}: video missing (expected from the video_path template)")
        if self._video is None or self._video.path != span.path:
            self.close_video()
            self._video = VideoFrames(span.path)
        half = 0.5 / self.ds.fps
        origin = self._video.origin  # where the file's first frame is: 0 unless a writer offset it
        targets = origin + span.from_s + ts
        end = origin + span.to_s if span.to_s is not None else None
        h, w = ep.extra.get("sketchify/height"), ep.extra.get("sketchify/width")
        crop = (int(h), int(w)) if h and w else None
        decoded = self._video.span(origin + span.from_s, end, half, lambda f: self._jpeg.submit(f, crop))
        if end is None:  # v2.1: one episode per file
            self.close_video()
        picked = match_frames(decoded, targets, half, span.path, ep.index)
        return [Frame(format="jpeg", data=job.result()) for job in picked]

    def _image_frames(self, ep: EpisodeEntry, camera: str) -> list[Frame]:
        """``image`` features: PNG / JPEG bytes in the parquet, passed through untouched."""
        from sketchify.episodes.images import sniff_format

        table, names = self.tables.table(ep.data_path)
        if camera not in names:
            raise EpisodeFailure(ep.data_path, f"episode {ep.index}: parquet without declared column {camera}")
        mask = np.asarray(table.column("episode_index").to_numpy(zero_copy_only=False)) == ep.index
        frames = []
        for cell in table.filter(mask).column(camera).to_pylist():
            data = cell.get("bytes") if isinstance(cell, dict) else cell
            if not isinstance(data, bytes | bytearray) or not data:
                raise EpisodeFailure(ep.data_path, f"episode {ep.index}: {camera} has no image bytes")
            fmt = sniff_format(bytes(data))
            if fmt is None:
                raise EpisodeFailure(ep.data_path, f"episode {ep.index}: {camera} bytes are neither JPEG nor PNG")
            frames.append(Frame(format=fmt, data=bytes(data)))
        return frames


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


# -- inspect ------------------------------------------------------------------------------------


def inspect_dataset(entry: dict[str, Any], root: Path, pipeline: Pipeline) -> None:
    """Fill the ``inspect --json`` entry of a dataset from its metadata and parquet rows only."""
    ds = LeRobotDataset(root)
    entry["format"] = "lerobot"
    entry["profile"] = ds.version
    total = sum(e.length for e in ds.episodes)
    entry["duration_s"] = round(total / ds.fps, 6)
    entry["topics"] = [
        {"name": k, "type": _feature_type(f), "count": total, "encoding": "lerobot"}
        for k, f in sorted(ds.features.items())
    ]
    entry["images"] = [_camera_entry(ds, k) for k in ds.cameras]
    choice = choose(ds, pipeline)
    entry["lerobot"] = {
        "codebase_version": ds.version,
        "fps": ds.fps,
        "camera_keys": ds.cameras,
        "features": {k: {"dtype": f.get("dtype"), "shape": f.get("shape")} for k, f in ds.features.items()},
        "total_episodes": len(ds.episodes),
        "camera": choice.camera,
        "action_feature": choice.action,
    }
    if choice.camera is not None:
        entry["image"] = _camera_entry(ds, choice.camera)
    problems = [e for e in (choice.camera_error, choice.action_error) if e is not None]
    if problems:
        entry["warnings"].extend(str(e) for e in problems[1:])
        raise problems[0]
    tables = _Tables(["timestamp", "episode_index", "frame_index", "task_index", STAMP_COLUMN, choice.action or "", choice.state or ""])
    base = safe_id(root.resolve().name)
    for ep in ds.episodes:
        try:
            rows = episode_rows(ds, ep, choice, tables)
        except EpisodeFailure as err:
            entry["warnings"].append(str(err))
            continue
        for key, span in ep.videos.items():
            if not span.path.is_file():
                entry["warnings"].append(f"{span.path}: episode {ep.index}: video {key} missing")
        instruction = pipeline.language.text or (ep.tasks[0] if ep.tasks else ds.tasks.get(rows.task_index or 0))
        key = ep.extra.get(KEY_COLUMN)
        entry["episodes"].append({
            "id": key if isinstance(key, str) and key else f"{base}_{ep.index:06d}",
            "frames": int(rows.stamps_ns.size),
            "action_dim": int(rows.actions.shape[1]),
            "start_ns": int(rows.stamps_ns[0]),
            "end_ns": int(rows.stamps_ns[-1]),
            "instruction": instruction,
            "action_names": list(feature_names(ds, choice.action or "", rows.actions.shape[1], "a")),
            "state_dim": None if rows.state is None else int(rows.state.shape[1]),
            "dropped_frames": 0,
            "episode_index": ep.index,
        })  # fmt: skip
    if not entry["episodes"]:
        raise RecordingError(root, "no readable episodes")


def _feature_type(f: dict[str, Any]) -> str:
    shape = f.get("shape") or []
    dims = "x".join(str(s) for s in shape)
    return f"{f.get('dtype')}[{dims}]" if shape else str(f.get("dtype"))


def _camera_entry(ds: LeRobotDataset, key: str) -> dict[str, Any]:
    f = ds.features[key]
    info = f.get("info") or {}
    shape = f.get("shape") or [None, None, None]
    names = f.get("names") or []
    h, w = (shape[0], shape[1]) if list(names)[:1] != ["channels"] else (shape[1], shape[2])
    codec = info.get("video.codec") or (f.get("dtype") if f.get("dtype") == "image" else None)
    return {
        "topic": key,
        "width": int(info.get("video.width") or w or 0) or None,
        "height": int(info.get("video.height") or h or 0) or None,
        "encoding": codec,
    }
