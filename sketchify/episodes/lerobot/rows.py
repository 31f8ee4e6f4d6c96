"""An episode's parquet rows: timestamps, stamps, actions, state and task."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sketchify.episodes.lerobot.choice import Choice
from sketchify.episodes.lerobot.errors import EpisodeFailure
from sketchify.episodes.lerobot.metadata import (
    STAMP_COLUMN,
    EpisodeEntry,
    LeRobotDataset,
    one_line,
    read_parquet,
)


class Tables:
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
                raise EpisodeFailure(path, f"unreadable parquet: {one_line(err)}") from None
            cols = [c for c in self.columns if c in schema.names]
            self._cache[path] = (read_parquet(path, cols), set(schema.names))
        return self._cache[path]


@dataclass(frozen=True)
class Rows:
    timestamps: np.ndarray  # float64 (T,) seconds from the episode start
    stamps_ns: np.ndarray  # int64 (T,)
    actions: np.ndarray  # float32 (T, A)
    state: np.ndarray | None  # float32 (T, S)
    task_index: int | None

    def head(self, n: int) -> Rows:
        """The first ``n`` rows."""
        state = None if self.state is None else self.state[:n]
        return Rows(self.timestamps[:n], self.stamps_ns[:n], self.actions[:n], state, self.task_index)


def episode_rows(ds: LeRobotDataset, ep: EpisodeEntry, choice: Choice, tables: Tables) -> Rows:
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
        raise EpisodeFailure(ep.data_path, f"episode {ep.index}: column {name} is not numeric: {one_line(err)}") from None
    return arr.reshape(len(arr), -1)


def _int_column(rows: Any, name: str) -> np.ndarray:
    """An int64 column (scalars or one-element lists) without a float round trip."""
    col = rows.column(name).combine_chunks()
    if hasattr(col, "flatten") and hasattr(col.type, "value_type"):
        col = col.flatten()
    return np.asarray(col.to_numpy(zero_copy_only=False), np.int64).reshape(-1)
