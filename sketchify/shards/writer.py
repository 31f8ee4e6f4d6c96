"""Deterministic WebDataset tar shards.

The same samples give the same bytes: members of a sample are written in sorted name order, every
tar header has fixed mtime/uid/gid/mode/owner names (``shards.tar``), JSON is dumped with sorted keys and ``.npy``
files come from ``np.lib.format.write_array``. Samples follow in the order they are written. A
shard is written under ``<name>.tmp``, fsynced and renamed, so a reader never sees half a shard.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sketchify.atomic import fsync_dir, tmp_path
from sketchify.shards import tar
from sketchify.shards.errors import ShardError
from sketchify.shards.sample import ShardSample


def encode_npy(array: np.ndarray) -> bytes:
    """``array`` as .npy bytes (format 1.0, no pickle), identical for identical arrays."""
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.ascontiguousarray(array), allow_pickle=False)
    return buf.getvalue()


def encode_json(obj: Any) -> bytes:
    """Canonical JSON: sorted keys, no whitespace, UTF-8, no NaN."""
    return json.dumps(
        obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False
    ).encode()


def frame_digits(n_frames: int) -> int:
    """Zero-padding of frame numbers so that names sort in frame order (at least 4 digits)."""
    return max(4, len(str(max(n_frames - 1, 0))))


def camera_order(cameras: Iterable[str]) -> list[str]:
    """Cameras in the order their members sort (``obs.<camera>.NNNN``: "top." before "top_l")."""
    return sorted(cameras, key=lambda c: c + ".")


def ordered_members(
    key: str,
    meta: dict[str, Any],
    goal: bytes,
    sketch: bytes,
    actions: np.ndarray,
    timestamps: np.ndarray,
    state: np.ndarray | None,
    frames: Mapping[str | None, Iterable[tuple[str, bytes]]],
    n_frames: int,
) -> Iterator[tuple[str, bytes]]:
    """(member name, bytes) of one sample in sorted name order: actions, goal, meta, the frames,
    sketch, state, timestamps. ``frames``: ``{None: frames}`` for one camera (``obs.NNNN.jpg``),
    else ``{camera: frames}`` (``obs.<camera>.NNNN.jpg``); each is pulled only as its members
    are written, so a writer streams frames without holding them."""
    digits = frame_digits(n_frames)
    yield f"{key}.actions.npy", encode_npy(np.asarray(actions).astype("float32", copy=False))
    yield f"{key}.goal.jpg", goal
    yield f"{key}.meta.json", encode_json(meta)
    if None in frames:
        for i, (ext, data) in enumerate(frames[None]):
            yield f"{key}.obs.{i:0{digits}d}.{ext}", data
    else:
        for camera in camera_order(c for c in frames if c is not None):
            for i, (ext, data) in enumerate(frames[camera]):
                yield f"{key}.obs.{camera}.{i:0{digits}d}.{ext}", data
    yield f"{key}.sketch.png", sketch
    if state is not None:
        yield f"{key}.state.npy", encode_npy(np.asarray(state).astype("float32", copy=False))
    yield f"{key}.timestamps.npy", encode_npy(np.asarray(timestamps).astype("int64", copy=False))


def sample_members(sample: ShardSample) -> list[tuple[str, bytes]]:
    """(member name, bytes) of ``sample``, sorted by name."""
    frames: dict[str | None, Any] = dict(sample.views) if sample.views else {None: sample.obs}
    return list(ordered_members(
        sample.key, sample.meta, sample.goal, sample.sketch, sample.actions, sample.timestamps,
        sample.state, frames, len(sample),
    ))  # fmt: skip


@dataclass(frozen=True)
class ShardInfo:
    """What the manifest records about one finished shard."""

    name: str
    sha256: str
    bytes: int
    episodes: int
    steps: int
    keys: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "sha256": self.sha256,
            "bytes": self.bytes,
            "episodes": self.episodes,
            "steps": self.steps,
            "keys": list(self.keys),
        }


class _HashingFile:
    """A write-only file that hashes and counts what goes through it."""

    def __init__(self, f: io.BufferedWriter) -> None:
        self._f = f
        self.digest = hashlib.sha256()
        self.size = 0

    def write(self, data: bytes) -> None:
        self._f.write(data)
        self.digest.update(data)
        self.size += len(data)


class ShardWriter:
    """Context manager writing one shard atomically::

        with ShardWriter(out / "shard-000000.tar") as w:
            w.write(sample)
        w.info  # ShardInfo once the shard is in place

    Any error (a full disk included) removes the temp file and raises ShardError naming the shard.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.tmp = tmp_path(self.path)
        self.info: ShardInfo | None = None
        self._keys: list[str] = []
        self._steps = 0
        self._file: io.BufferedWriter | None = None
        self._hash: _HashingFile | None = None

    def __enter__(self) -> ShardWriter:
        try:
            self._file = open(self.tmp, "wb")
            self._hash = _HashingFile(self._file)
        except OSError as err:
            self._discard()
            raise ShardError(f"{self.path}: cannot write shard: {err}") from err
        return self

    def write(self, sample: ShardSample) -> None:
        if sample.key in self._keys:
            raise ShardError(f"{self.path}: duplicate sample key {sample.key!r}")
        assert self._hash is not None, "ShardWriter used outside 'with'"
        try:
            for name, data in sample_members(sample):
                self._hash.write(tar.member(name, data))
        except OSError as err:
            raise ShardError(f"{self.path}: cannot write shard: {err}") from err
        self._keys.append(sample.key)
        self._steps += len(sample)

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self._discard()
            return
        try:
            self._finish()
        except OSError as err:
            self._discard()
            raise ShardError(f"{self.path}: cannot write shard: {err}") from err

    def _finish(self) -> None:
        assert self._file is not None and self._hash is not None
        self._hash.write(tar.archive_end(self._hash.size))
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        os.replace(self.tmp, self.path)
        fsync_dir(self.path.parent)
        self.info = ShardInfo(
            name=self.path.name,
            sha256=self._hash.digest.hexdigest(),
            bytes=self._hash.size,
            episodes=len(self._keys),
            steps=self._steps,
            keys=tuple(self._keys),
        )

    def _discard(self) -> None:
        if self._file is not None:
            with contextlib.suppress(Exception):
                self._file.close()
        with contextlib.suppress(OSError):
            self.tmp.unlink()


def write_shard(path: str | Path, samples: list[ShardSample]) -> ShardInfo:
    """Write ``samples`` (in this order) to the shard ``path``."""
    with ShardWriter(path) as writer:
        for sample in samples:
            writer.write(sample)
    assert writer.info is not None
    return writer.info


def sha256_file(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
