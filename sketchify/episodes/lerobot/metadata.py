"""A dataset root's metadata: ``meta/info.json``, the tasks and one entry per episode (no data
or video file is opened)."""

from __future__ import annotations

import bisect
import json
import string
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from sketchify.episodes.errors import RecordingError

INFO = Path("meta") / "info.json"
VERSIONS = ("v2.0", "v2.1", "v3.0")
CAMERA_DTYPES = ("video", "image")
STAMP_COLUMN = "sketchify.stamp_ns"  # exact int64 stamps, written by our exporter
KEY_COLUMN = "sketchify/key"  # the shard sample key, in our exporter's meta/episodes
STATE_FEATURE = "observation.state"
VIDEO_COLUMNS = ("chunk_index", "file_index", "from_timestamp", "to_timestamp")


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



@dataclass(frozen=True)
class VideoSpan:
    """Where one episode's frames of one camera are: a file and a time range inside it."""

    path: Path
    from_s: float
    to_s: float | None  # None: to the end of the file (v2.1)
    # The earliest segment of the same file and the start of the one after this, from every
    # episode's metadata: writers disagree on whether to_s is the end of the segment or its
    # last frame's time, so the next segment's start is what keeps its frames out of this one.
    first_s: float = 0.0
    next_s: float | None = None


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
            table = read_parquet(path, None)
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
        return {int(d["task_index"]): str(d["task"]) for d in read_jsonl(path, ("task_index", "task"))}

    def _read_episodes(self) -> list[EpisodeEntry]:
        rows = self._v3_rows() if self.v3 else read_jsonl(
            self.root / "meta" / "episodes.jsonl", ("episode_index", "length")
        )
        entries = _with_neighbours([self._entry(row) for row in rows])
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
            table = read_parquet(path, None)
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


def _with_neighbours(entries: list[EpisodeEntry]) -> list[EpisodeEntry]:
    """The entries with each span's ``first_s`` and ``next_s`` among the spans of its file."""
    starts: dict[Path, list[float]] = {}
    for e in entries:
        for span in e.videos.values():
            starts.setdefault(span.path, []).append(span.from_s)
    for path in starts:
        starts[path] = sorted(set(starts[path]))
    out = []
    for e in entries:
        videos = {}
        for key, span in e.videos.items():
            froms = starts[span.path]
            after = bisect.bisect_right(froms, span.from_s)
            videos[key] = replace(span, first_s=froms[0], next_s=froms[after] if after < len(froms) else None)
        out.append(replace(e, videos=videos))
    return out


def read_parquet(path: Path, columns: list[str] | None) -> Any:
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not path.is_file():
        raise RecordingError(path, "no such file (expected from the dataset's metadata)")
    try:
        return pq.read_table(path, columns=columns)
    except (OSError, pa.ArrowException) as err:
        raise RecordingError(path, f"unreadable parquet: {one_line(err)}") from None


def read_jsonl(path: Path, need: tuple[str, ...]) -> list[dict[str, Any]]:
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


def one_line(err: BaseException) -> str:
    text = " ".join(str(err).split()) or type(err).__name__
    return text if len(text) <= 300 else text[:297] + "..."
