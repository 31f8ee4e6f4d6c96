"""Training windows from relabel shards: an IterableDataset for torch's DataLoader.

One item is a window of D frames ending at a step t of an episode (padded at the episode start by
repeating the first frame), the tokenized actions of those D steps, which of them are real
(``valid``), and the episode's goal in the policy's modality (``sketch.png``, ``goal.jpg`` or the
instruction). Shards are split across DDP ranks and DataLoader workers (by shard when there are
enough, else by episode), windows pass through a shuffle buffer, and each window gets RT-1's random
crop. Every random draw comes from (seed, rank, worker, epoch or item number), so the stream is the
same on every run and can be fast-forwarded without decoding a pixel (``skip_batches``, for
``--resume``).
"""

from __future__ import annotations

import dataclasses
import io
import itertools
import json
import tarfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

from sketchify.policy.action_tokenizer import ActionTokenizer
from sketchify.policy.errors import PolicyError
from sketchify.policy.instruction import instruction_ids
from sketchify.policy.preprocess import centre_box, crop_resize, random_box, relative_to, within
from sketchify.shards import ShardError, ShardSample, read_shard, shard_paths


@dataclass(frozen=True)
class WindowConfig:
    goal: str  # "sketch" | "image" | "language"
    image_size: int
    history: int
    crop_scale: float
    view: tuple[float, float, float] = (0.0, 0.0, 1.0)  # PolicyConfig.view
    random_crop: bool = True
    shuffle_buffer: int = 512
    seed: int = 0
    instruction_buckets: int = 4096
    instruction_words: int = 32
    cache_mb: int = 0  # decoded frames kept in memory per data worker (0: decode every window)
    chunk: int = 1  # actions predicted per step (action chunking; 1: RT-1)
    state: bool = False  # give each window its frames' state vectors (``state.npy``)
    shift_px: int = 0  # DrQ's random shift of the whole window (TrainConfig.shift_px); 0: none
    goal_view: tuple[float, float, float] = (0.0, 0.0, 1.0)  # PolicyConfig.goal_view
    cameras: tuple[str, ...] = ()  # PolicyConfig.cameras (the goal camera first); (): ``obs`` alone


class DecodedCache:
    """Decoded frames and goals of episodes, up to a byte budget.

    A window of D frames decodes D JPEGs, and every frame of an episode is in D windows; a small
    data set (a sim recipe's few hundred episodes) fits in memory decoded, which takes the JPEG
    decoder off the training step. Episodes that do not fit are decoded per window as before.
    """

    def __init__(self, budget_mb: int) -> None:
        self.budget = budget_mb * 1024 * 1024
        self.used = 0
        # Keyed by the encoded bytes themselves: exact, whatever the episode keys of several
        # relabel outputs are, and shards re-read every epoch hit the same entries.
        self.frames: dict[bytes, np.ndarray] = {}

    def get(self, data: bytes, what: str) -> np.ndarray:
        found = self.frames.get(data)
        if found is not None:
            return found
        image = _decode(data, what)
        image.setflags(write=False)
        if self.used + image.nbytes + len(data) <= self.budget:
            self.frames[data] = image
            self.used += image.nbytes + len(data)
        return image


def find_shards(paths: Sequence[str | Path]) -> list[Path]:
    """Shard files of relabel outputs (directories, checked against their manifest) or .tar files."""
    found: list[Path] = []
    for p in paths:
        path = Path(p)
        if not path.exists():
            raise PolicyError(f"{path}: no such shard directory or file")
        found += shard_paths(path, verify=True)
    if not found:
        raise PolicyError(f"{', '.join(map(str, paths))}: no shards")
    return found


def _shard_arrays(path: Path, member: str) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
    """Each sample's ``member`` array (e.g. "actions.npy") and its meta.json, reading only those
    members of the tar."""
    arrays: dict[str, np.ndarray] = {}
    metas: dict[str, dict[str, Any]] = {}
    try:
        with tarfile.open(path, mode="r:") as tar:
            for info in tar:  # image members are skipped over, never read
                key, _, ext = info.name.partition(".")
                if ext not in (member, "meta.json"):
                    continue
                data = tar.extractfile(info).read()  # type: ignore[union-attr]
                if ext == member:
                    arrays[key] = np.load(io.BytesIO(data), allow_pickle=False)
                else:
                    metas[key] = json.loads(data)
    except (OSError, tarfile.TarError, ValueError) as err:
        raise PolicyError(f"{path}: unreadable shard: {err}") from err
    for key, a in arrays.items():
        if a.ndim != 2:
            raise PolicyError(f"{path}: sample {key!r}: {member} is not (T, N)")
    return arrays, metas


def _shard_actions(path: Path) -> Iterator[tuple[str, np.ndarray, tuple[str, ...]]]:
    """(key, actions, action names) of each sample."""
    actions, metas = _shard_arrays(path, "actions.npy")
    for key, a in actions.items():
        yield key, a.astype(np.float32), tuple(metas.get(key, {}).get("action_names") or ())


def state_statistics(shards: Sequence[Path]) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation (S,) of every state vector of every episode. Every sample must
    carry ``state.npy`` of one length; a dimension that never varies gets std 1 (so a value that
    differs at inference is not blown up by a tiny divisor)."""
    chunks: list[np.ndarray] = []
    for path in shards:
        states, metas = _shard_arrays(path, "state.npy")
        for key in metas:
            if key not in states:
                raise PolicyError(f"{path}: sample {key!r} has no state.npy: train without --state, or "
                                  f"relabel with a pipeline [actions] state_topic")
            if chunks and states[key].shape[1] != chunks[0].shape[1]:
                raise PolicyError(f"{path}: sample {key!r} has {states[key].shape[1]} state values, "
                                  f"others have {chunks[0].shape[1]}")
            chunks.append(states[key].astype(np.float64))
    if not chunks:
        raise PolicyError(f"{shards[0]}: the shards hold no episodes")
    data = np.concatenate(chunks)
    std = data.std(axis=0)
    return data.mean(axis=0), np.where(std > 1e-6, std, 1.0)


@dataclass(frozen=True)
class ShardSurvey:
    """What the samples' meta.json say of their images (the images themselves are not read)."""

    frame_sizes: dict[tuple[int, int], int]  # episodes with frames of each (height, width)
    goal_view: tuple[float, float, float]  # relabel's [goal] view, the same for every sample
    goal_size: int  # the side in pixels of goals made from a view (0: none was)
    # Each (camera names, goal camera) the samples have -> the first "shard: sample" with it. A
    # one-camera sample's camera is named after its topic, as relabel names a listed camera.
    cameras: dict[tuple[tuple[str, ...], str], str] = dataclasses.field(default_factory=dict)
    # Per camera of several-camera samples: episodes with frames of each (height, width).
    camera_sizes: dict[str, dict[tuple[int, int], int]] = dataclasses.field(default_factory=dict)


def _sample_cameras(meta: dict[str, Any]) -> tuple[tuple[str, ...], str]:
    """(camera names, goal camera) of a sample's meta.json."""
    from sketchify.pipeline import camera_name

    if meta.get("cameras"):
        return tuple(str(c.get("name")) for c in meta["cameras"]), str(meta.get("goal_camera"))
    name = camera_name(str((meta.get("image") or {}).get("topic") or ""))
    return (name,), name


def survey(shards: Sequence[Path]) -> ShardSurvey:
    sizes: dict[tuple[int, int], int] = {}
    views: dict[tuple[float, ...], str] = {}
    cameras: dict[tuple[tuple[str, ...], str], str] = {}
    camera_sizes: dict[str, dict[tuple[int, int], int]] = {}
    goal_size = 0
    for path in shards:
        _, metas = _shard_arrays(path, "actions.npy")
        for key, meta in metas.items():
            image = meta.get("image") or {}
            if "height" in image and "width" in image:
                size = (int(image["height"]), int(image["width"]))
                sizes[size] = sizes.get(size, 0) + 1
            cameras.setdefault(_sample_cameras(meta), f"{path}: sample {key!r}")
            for camera in meta.get("cameras") or ():
                if "height" in camera and "width" in camera:
                    counts = camera_sizes.setdefault(str(camera.get("name")), {})
                    size = (int(camera["height"]), int(camera["width"]))
                    counts[size] = counts.get(size, 0) + 1
            view = tuple(float(v) for v in (meta.get("goal") or {}).get("view", (0.0, 0.0, 1.0)))
            views.setdefault(view, f"{path}:{key}")
            goal_size = max(goal_size, int((meta.get("goal") or {}).get("size", 0)))
    if len(views) > 1:
        (a, wa), (b, wb) = list(views.items())[:2]
        raise PolicyError(f"{wb}: its goal shows the view {list(b)} of the frame, {wa}'s {list(a)}: "
                          f"relabel every input with one [goal] view")
    view = next(iter(views), (0.0, 0.0, 1.0))
    return ShardSurvey(sizes, (view[0], view[1], view[2]), goal_size, cameras, camera_sizes)


def resolve_cameras(request: Sequence[str], found: ShardSurvey) -> tuple[str, ...]:
    """The cameras a policy trains on (``PolicyConfig.cameras``) for ``--cameras`` ``request``
    (names, or ``all``; empty: the goal camera), checked against every sample: each must have
    them all, with the same goal camera, which goes first. The goal camera alone is ``()``, so
    such a run is the one-camera run it always was."""
    if not request or not found.cameras:
        return ()
    (_, goal), _ = next(iter(found.cameras.items()))
    if tuple(request) == ("all",):
        wanted = [goal] + [c for (cams, _), _ in found.cameras.items() for c in cams]
    else:
        if goal not in request:
            raise PolicyError(f"--cameras {','.join(request)}: must include the goal camera {goal} "
                              f"(the goal shows its view, fused with its frames)")
        wanted = [goal, *request]
    cameras = tuple(dict.fromkeys(wanted))
    for (cams, sample_goal), where in found.cameras.items():
        missing = [c for c in cameras if c not in cams]
        if missing:
            raise PolicyError(f"{where} has no camera {missing[0]} (its cameras: {', '.join(cams)}); "
                              f"relabel it with that camera in [source] image_topics, or leave it out of --cameras")
        if sample_goal != goal:
            raise PolicyError(f"{where}: its goal camera is {sample_goal}, other samples' {goal}: "
                              f"train on several cameras with one goal camera")
    return cameras if len(cameras) > 1 else ()


def action_statistics(shards: Sequence[Path]) -> tuple[np.ndarray, tuple[str, ...]]:
    """Every action of every episode (N, A) and the action names, checked to agree across samples."""
    chunks, names, where = [], None, None
    for path in shards:
        for key, actions, sample_names in _shard_actions(path):
            a = actions.shape[1]
            if names is None:
                names, where = sample_names or tuple(f"a{i}" for i in range(a)), f"{path}:{key}"
            if a != len(names) or (sample_names and sample_names != names):
                raise PolicyError(f"{path}: sample {key!r} has actions {sample_names or a}, "
                                  f"but {where} has {names}")
            chunks.append(actions)
    if not chunks:
        raise PolicyError(f"{shards[0]}: the shards hold no episodes")
    return np.concatenate(chunks), names


def _decode(data: bytes, what: str) -> np.ndarray:
    from sketchify.episodes.images import decode_compressed

    try:
        return decode_compressed(data)
    except Exception as err:
        raise PolicyError(f"{what}: {err}") from err


def make_window(sample: ShardSample, t: int, tokenizer: ActionTokenizer, cfg: WindowConfig,
                rng: np.random.Generator, cache: DecodedCache | None = None) -> dict[str, np.ndarray]:
    """The training item for the window of ``cfg.history`` frames ending at step ``t``."""
    index = np.arange(t - cfg.history + 1, t + 1)
    valid = index >= 0
    index = np.maximum(index, 0)  # the episode start repeats the first frame
    # RT-1's crop, of a whole image; the goal camera's is taken inside the policy's view, the other
    # cameras' in their whole image (``view`` is a square of the goal camera's picture).
    crop = random_box(cfg.crop_scale, rng) if cfg.random_crop else centre_box(cfg.crop_scale)
    box = within(cfg.view, crop)

    def decode(data: bytes, what: str) -> np.ndarray:
        return _decode(data, what) if cache is None else cache.get(data, what)

    def window_frames(frames: Sequence[tuple[str, bytes]], box: tuple[float, float, float],
                      what: str) -> np.ndarray:
        decoded = {i: crop_resize(decode(frames[i][1], f"{sample.key} {what}{i}"), box, cfg.image_size)
                   for i in set(index.tolist())}
        return np.stack([shifted(decoded[i], shift) for i in index])  # (D, S, S, 3) uint8

    # Step i's targets are the actions of steps i .. i + C - 1; those past the episode's end are
    # masked out of the loss (``future``), as ACT pads its chunks.
    ahead = index[:, None] + np.arange(cfg.chunk)[None, :]  # (D, C)
    future = ahead < len(sample)
    actions = sample.actions[np.minimum(ahead, len(sample) - 1)]  # (D, C, A)
    shift = _draw_shift(cfg.shift_px, rng)  # the same for every camera's frames and the goal
    if cfg.cameras:
        missing = [c for c in cfg.cameras if c not in sample.views]
        if missing:
            raise PolicyError(f"{sample.key}: no camera {missing[0]} in the shard (its cameras: "
                              f"{', '.join(sample.views) or 'one, unnamed'})")
        frames = np.stack([window_frames(sample.views[c], box if k == 0 else crop, f"camera {c} frame ")
                           for k, c in enumerate(cfg.cameras)], axis=1)  # (D, K, S, S, 3) uint8
    else:
        frames = window_frames(sample.obs, box, "frame ")  # (D, S, S, 3) uint8
    item = {
        "frames": frames,
        "tokens": tokenizer.tokenize(actions).reshape(len(index), -1),  # (D, C*A) int64
        "valid": valid,  # (D,) bool
        "future": future,  # (D, C) bool
    }
    if cfg.state:
        if sample.state is None:
            raise PolicyError(f"{sample.key}: no state.npy in the shard (train without --state)")
        item["state"] = np.asarray(sample.state[index], np.float32)  # (D, S)
    if cfg.goal == "language":
        item["instruction"] = instruction_ids(
            sample.meta.get("instruction"), cfg.instruction_buckets, cfg.instruction_words
        )  # (words,) int64
    else:
        data = sample.sketch if cfg.goal == "sketch" else sample.goal
        goal_box = relative_to(cfg.goal_view, box)  # the goal shows only its view of the frame
        item["goal"] = shifted(crop_resize(decode(data, f"{sample.key} {cfg.goal}"), goal_box, cfg.image_size), shift)
    return item


def _draw_shift(px: int, rng: np.random.Generator) -> tuple[int, int] | None:
    """(dx, dy) in [-px, px], drawn after the crop box (so px = 0 leaves the stream as it was)."""
    if px <= 0:
        return None
    dx, dy = rng.integers(-px, px + 1, size=2)
    return int(dx), int(dy)


def shifted(image: np.ndarray, shift: tuple[int, int] | None) -> np.ndarray:
    """uint8 (S, S, 3) moved by (dx, dy) pixels, the edge pixels repeated into the gap (DrQ's
    pad-and-crop)."""
    if shift is None or shift == (0, 0):
        return image
    dx, dy = shift
    p = max(abs(dx), abs(dy))
    padded = np.pad(image, ((p, p), (p, p), (0, 0)), mode="edge")
    h, w = image.shape[:2]
    return padded[p - dy : p - dy + h, p - dx : p - dx + w]


def shuffled(items: Iterator[Any], size: int, rng: np.random.Generator) -> Iterator[Any]:
    """A shuffle buffer of ``size`` over an endless stream."""
    buffer = list(itertools.islice(items, size))
    for item in items:
        i = int(rng.integers(len(buffer)))
        yield buffer[i]
        buffer[i] = item
    rng.shuffle(buffer)  # only reached when the stream ends
    yield from buffer


def batches_before(step: int, workers: int, worker: int) -> int:
    """Batches worker ``worker`` made for the first ``step`` batches: DataLoader takes them in turn."""
    return len(range(worker, step, workers))


class ShardWindows(IterableDataset):
    """Endless training windows (dicts of numpy arrays), one rank's share of the shards."""

    def __init__(self, shards: Sequence[Path], tokenizer: ActionTokenizer, cfg: WindowConfig,
                 rank: int = 0, world_size: int = 1, batch_size: int = 1, skip_batches: int = 0) -> None:
        self.shards = list(shards)
        self.tokenizer = tokenizer
        self.cfg = cfg
        self.rank, self.world_size = rank, world_size
        self.batch_size, self.skip_batches = batch_size, skip_batches

    def __iter__(self) -> Iterator[dict[str, np.ndarray]]:
        info = get_worker_info()
        workers, worker = (info.num_workers, info.id) if info else (1, 0)
        slot, slots = self.rank * workers + worker, self.world_size * workers
        skip = batches_before(self.skip_batches, workers, worker) * self.batch_size
        refs = shuffled(self._windows(slot, slots), self.cfg.shuffle_buffer,
                        np.random.default_rng([self.cfg.seed, slot, 1]))
        cache = DecodedCache(self.cfg.cache_mb) if self.cfg.cache_mb > 0 else None
        for n, (sample, t) in enumerate(refs):
            if n >= skip:  # fast-forward for --resume: nothing decoded
                rng = np.random.default_rng([self.cfg.seed, slot, 2, n])
                yield make_window(sample, t, self.tokenizer, self.cfg, rng, cache)

    def _windows(self, slot: int, slots: int) -> Iterator[tuple[ShardSample, int]]:
        """(episode, step) of this slot's episodes, epoch after epoch, shards in a per-epoch order."""
        by_shard = len(self.shards) >= slots
        for epoch in itertools.count():
            order = np.random.default_rng([self.cfg.seed, epoch, 0]).permutation(len(self.shards))
            mine = order[slot::slots] if by_shard else order
            produced = 0
            episode = 0
            for s in mine:
                for sample in self._read(self.shards[s]):
                    episode += 1
                    if by_shard or (episode - 1) % slots == slot:
                        produced += len(sample)
                        yield from ((sample, t) for t in range(len(sample)))
            if produced == 0:
                raise PolicyError(f"{self.shards[0].parent}: no training windows for data slot {slot} "
                                  f"of {slots} (fewer episodes than workers x ranks?)")

    def _read(self, path: Path) -> Iterator[ShardSample]:
        try:
            yield from read_shard(path)
        except ShardError as err:
            raise PolicyError(str(err)) from err


def collate(items: list[dict[str, np.ndarray]]) -> dict[str, torch.Tensor]:
    """Stack the windows into a batch: frames (B, D, S, S, 3) uint8 ((B, D, K, S, S, 3) for K
    cameras), tokens (B, D, A), ..."""
    return {k: torch.from_numpy(np.stack([it[k] for it in items])) for k in items[0]}
