"""Read shards back: ``open_shards(OUT)`` -> ShardSample per episode, in manifest order."""

from __future__ import annotations

import io
import json
import tarfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from sketchify.shards.errors import ShardError
from sketchify.shards.manifest import MANIFEST_NAME, read_manifest
from sketchify.shards.sample import ShardSample, check_key
from sketchify.shards.writer import sha256_file


def shard_paths(out: str | Path, verify: bool = True) -> list[Path]:
    """The shards of ``out`` in manifest order; each checked against its sha256 when ``verify``."""
    out = Path(out)
    if out.is_file():
        return [out]
    if not (out / MANIFEST_NAME).exists() and not verify:
        return sorted(out.glob("shard-*.tar"))
    manifest = read_manifest(out)
    paths = []
    for entry in manifest["shards"]:
        path = out / entry["name"]
        if verify:
            if not path.is_file():
                raise ShardError(f"{path}: listed in the manifest but missing")
            if sha256_file(path) != entry["sha256"]:
                raise ShardError(f"{path}: sha256 differs from the manifest (damaged or replaced)")
        paths.append(path)
    return paths


def open_shards(out: str | Path, verify: bool = True) -> Iterator[ShardSample]:
    """Every sample of the relabel output ``out`` (a directory, or one .tar file)."""
    for path in shard_paths(out, verify=verify):
        yield from read_shard(path)


def read_shard(path: str | Path) -> Iterator[ShardSample]:
    """The samples of one shard, in the order they were written."""
    path = Path(path)
    try:
        with tarfile.open(path, mode="r:") as tar:
            key: str | None = None
            members: dict[str, bytes] = {}
            for info in tar:
                if not info.isfile():
                    raise ShardError(f"{path}: member {info.name!r} is not a regular file")
                k, _, ext = info.name.partition(".")
                if k != key:
                    if key is not None:
                        yield _sample(path, key, members)
                    key, members = check_key(k), {}
                f = tar.extractfile(info)
                assert f is not None
                members[ext] = f.read()
            if key is not None:
                yield _sample(path, key, members)
    except (OSError, tarfile.TarError) as err:
        raise ShardError(f"{path}: unreadable shard: {err}") from err


def _npy(path: Path, key: str, members: dict[str, bytes], ext: str) -> np.ndarray:
    try:
        return np.load(io.BytesIO(members[ext]), allow_pickle=False)
    except KeyError:
        raise ShardError(f"{path}: sample {key!r} has no {ext}") from None
    except ValueError as err:
        raise ShardError(f"{path}: sample {key!r}: bad {ext}: {err}") from err


def _sample(path: Path, key: str, members: dict[str, bytes]) -> ShardSample:
    try:
        meta = json.loads(members["meta.json"])
        goal, sketch = members["goal.jpg"], members["sketch.png"]
    except KeyError as err:
        raise ShardError(f"{path}: sample {key!r} has no {err.args[0]}") from None
    except json.JSONDecodeError as err:
        raise ShardError(f"{path}: sample {key!r}: bad meta.json: {err}") from err
    frames: dict[str | None, list[tuple[int, str, bytes]]] = {}
    for ext, data in members.items():
        parts = ext.split(".")
        # obs.NNNN.jpg (one camera) or obs.<camera>.NNNN.jpg (several)
        if parts[0] == "obs" and len(parts) in (3, 4) and parts[-2].isdigit():
            camera = parts[1] if len(parts) == 4 else None
            frames.setdefault(camera, []).append((int(parts[-2]), parts[-1], data))
    if None in frames and len(frames) > 1:
        raise ShardError(f"{path}: sample {key!r}: frames both of one camera and of named cameras")
    for camera, got in frames.items():
        got.sort()
        if [i for i, _, _ in got] != list(range(len(got))):
            what = f"camera {camera} " if camera is not None else ""
            raise ShardError(f"{path}: sample {key!r}: {what}frame numbers are not 0..{len(got) - 1}")
    views = {c: tuple((ext, data) for _, ext, data in got) for c, got in frames.items() if c is not None}
    obs = tuple((ext, data) for _, ext, data in frames.get(None, []))
    goal_camera = None
    if views:
        goal_camera = meta.get("goal_camera") if isinstance(meta, dict) else None
        if goal_camera not in views:
            raise ShardError(f"{path}: sample {key!r}: meta goal_camera {goal_camera!r} not among its cameras ({', '.join(views)})")
    state = _npy(path, key, members, "state.npy") if "state.npy" in members else None
    return ShardSample(
        key=key,
        meta=meta,
        goal=goal,
        sketch=sketch,
        actions=_npy(path, key, members, "actions.npy"),
        timestamps=_npy(path, key, members, "timestamps.npy"),
        obs=obs,
        state=state,
        views=views,
        goal_camera=goal_camera,
    )
