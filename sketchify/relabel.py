"""The main job: recordings -> hindsight sketch goals (T + A) -> WebDataset shards.

How the work is cut, and why the bytes do not depend on it:

* **Plan.** Recordings are found and sorted (``find_recordings``). Shard boundaries fall between
  recordings: recordings are packed in sorted order into shards of about ``episodes_per_shard``
  episodes (a recording with more episodes gets a shard of its own). With ``episodes.split =
  "file"`` each recording is one episode, so no pre-pass is needed; otherwise a cheap pre-pass
  (``inspect_recording``) counts the episodes first. The plan is therefore a function of the
  inputs and the config only, never of the worker count or of which shards exist already.
* **Shards are pure functions of their plan entry.** A worker reads its recordings, makes every
  goal with A (``make_goal``: every draw from (seed, episode key)) and T (the goal frames of its
  shard batched through one translator loaded once per worker), and writes one shard under a
  temporary name, fsynced and renamed. Samples are written in plan order. Each worker runs torch
  with ``threads`` threads (default 1), a config value like the seed, never derived from the
  worker count: T's float reductions are split by thread, and 1 vs 2 threads was seen to move a
  sketch pixel by one grey level. The number of workers is then free (workers x threads <= cores).
* **Workers die with the main process** (Linux ``PR_SET_PDEATHSIG``), so after a ``kill -9`` no
  orphan is still writing into OUT when ``--resume`` starts.
* **Manifest as the journal.** ``manifest.json`` is written before the first shard and rewritten
  atomically after each shard is in place, with the shard's sha256, size and the failures met
  while making it. ``--resume`` keeps a shard only if the manifest lists it and its sha256
  matches; everything else (missing shards, damaged ones, a shard renamed into place just before
  a ``kill -9`` but not yet listed, ``*.tmp`` leftovers) is removed and redone. Since each shard
  is deterministic, the resumed output is byte-identical to an uninterrupted run.
* ``failures.jsonl`` is the per-shard failures concatenated in shard order, so it is
  deterministic too.

Episode keys are the readers' episode ids; when two recordings would give the same ids (the same
file stem in two directories), the keys of both get the recording's relative path as prefix.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import logging
import multiprocessing
import os
import re
import signal
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sketchify import __version__
from sketchify.atomic import TMP_SUFFIX, fsync_dir
from sketchify.errors import SketchifyError
from sketchify.pipeline import Pipeline
from sketchify.shards import ShardSample, ShardWriter, shard_name
from sketchify.shards.manifest import (
    BUNDLED_TRANSLATOR,
    FAILURES_NAME,
    MANIFEST_NAME,
    MANIFEST_VERSION,
    read_manifest,
    write_failures,
    write_manifest,
)
from sketchify.shards.writer import sha256_file
from sketchify.translate.precisions import PRECISIONS

log = logging.getLogger("sketchify")

META_VERSION = 1
_SHARD_FILE = re.compile(r"^shard-\d{6}\.tar$")
# Fixed, so the bytes never follow an OpenCV default; level 1 is 4x faster than 6, 15% larger.
_PNG_COMPRESSION = 1


class RelabelError(SketchifyError):
    """The relabel job cannot start or had to stop (the message names the file)."""


# ---------------------------------------------------------------------------------------------
# Config and plan


@dataclass(frozen=True)
class RelabelConfig:
    """Everything ``sketchify relabel`` was asked to do."""

    inputs: tuple[str, ...]
    out: str
    pipeline: Pipeline = field(default_factory=Pipeline)
    translator: str | None = None  # checkpoint path; None: the bundled default
    workers: int | None = None  # None: the number of usable cores
    seed: int = 0
    episodes_per_shard: int | None = None  # None: pipeline.output.episodes_per_shard
    precision: str = "auto"  # one of sketchify.translate.precisions.PRECISIONS
    batch_size: int = 8  # goal frames per translator call
    # torch threads per worker. Part of the output's identity, like the seed: the translator's
    # float reductions are split by thread, so 1 and 2 threads can differ by one grey level.
    # Fixed here (never derived from the worker count) so --workers does not change the bytes.
    threads: int = 1
    resume: bool = False
    overwrite: bool = False
    progress: bool = True

    def __post_init__(self) -> None:
        if self.precision not in PRECISIONS:
            raise RelabelError(f"precision {self.precision!r}: must be one of {', '.join(PRECISIONS)}")
        if self.workers is not None and self.workers < 1:
            raise RelabelError(f"workers = {self.workers}: must be >= 1")
        if self.episodes_per_shard is not None and self.episodes_per_shard < 1:
            raise RelabelError(f"episodes_per_shard = {self.episodes_per_shard}: must be >= 1")
        if self.threads < 1:
            raise RelabelError(f"threads = {self.threads}: must be >= 1")
        if self.batch_size < 1:
            raise RelabelError(f"batch_size = {self.batch_size}: must be >= 1")
        if self.resume and self.overwrite:
            raise RelabelError("give either --resume or --overwrite, not both")

    @property
    def shard_size(self) -> int:
        return self.episodes_per_shard or self.pipeline.output.episodes_per_shard


@dataclass(frozen=True)
class RecordingPlan:
    path: str
    natural: str  # the id prefix the reader gives: safe_id(stem)
    prefix: str  # the key prefix used in the shards (== natural unless it collides)
    # A slice [start, stop) of a LeRobot dataset's episodes (their order in its metadata): a
    # dataset larger than a shard is cut into several plan entries, so shards keep their size
    # and workers share the dataset. None: the whole recording.
    episodes: tuple[int, int] | None = None

    @property
    def label(self) -> str:
        """How the manifest lists it: the path, with the slice of a cut dataset."""
        return self.path if self.episodes is None else f"{self.path}[{self.episodes[0]}:{self.episodes[1]}]"


@dataclass(frozen=True)
class ShardPlan:
    index: int
    recordings: tuple[RecordingPlan, ...]
    episodes: int  # planned (the pre-pass count); failures make the real number smaller

    @property
    def name(self) -> str:
        return shard_name(self.index)


@dataclass(frozen=True)
class WorkerSettings:
    """What a worker process needs (picklable: it crosses to spawned processes)."""

    out: str
    pipeline: Pipeline
    seed: int
    translator: str | None
    translator_sha256: str | None
    precision: str
    batch_size: int
    num_threads: int


@dataclass(frozen=True)
class ShardResult:
    entry: dict[str, Any]  # the manifest entry: name, sha256, bytes, episodes, steps, ...


@dataclass(frozen=True)
class RelabelSummary:
    episodes: int
    steps: int
    shards: int
    failures: int
    seconds: float
    reused_shards: int

    @property
    def exit_code(self) -> int:
        return 3 if self.failures else 0

    def line(self) -> str:
        reused = f" ({self.reused_shards} reused)" if self.reused_shards else ""
        return (
            f"relabelled {self.episodes} episodes, {self.steps} steps into {self.shards} shards"
            f"{reused}; {self.failures} failures; {self.seconds:.1f} s"
        )


def usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def worker_count(config: RelabelConfig) -> int:
    """Workers such that workers x threads <= cores (a larger --workers is capped, with a note)."""
    fit = max(1, usable_cores() // config.threads)
    if config.workers is None:
        return fit
    if config.workers > fit:
        log.info(
            "%d workers x %d threads > %d cores: using %d workers",
            config.workers,
            config.threads,
            usable_cores(),
            fit,
        )
        return fit
    return config.workers


def natural_id(path: str | Path) -> str:
    """The episode id prefix a reader gives a recording: safe_id of the file stem."""
    from sketchify.episodes import safe_id

    p = Path(path)
    return safe_id(p.name if p.is_dir() else p.stem)


def recording_prefixes(paths: Sequence[str]) -> list[RecordingPlan]:
    """Key prefixes, unique across ``paths``: recordings whose ids could clash get their path
    relative to the inputs' common parent instead of their stem.

    Ids clash when two stems are equal (``a/run.bag``, ``b/run.bag``), or when one stem looks
    like another's split episode (``run`` -> ``run_000``, ``run_001``; beside ``run_000.mcap``).
    """
    from sketchify.episodes import safe_id

    naturals = [natural_id(p) for p in paths]
    clashing = _clashing(naturals)
    root = _common_parent(paths)
    taken = {n for n in naturals if n not in clashing}
    plans = []
    for path, natural in zip(paths, naturals, strict=True):
        prefix = natural
        if natural in clashing:
            prefix = base = safe_id(_relative(path, root))
            k = 2
            while _clashes(prefix, taken):  # still like another recording's ids: number it
                prefix, k = f"{base}-{k}", k + 1
            taken.add(prefix)
        plans.append(RecordingPlan(path=str(path), natural=natural, prefix=prefix))
    return plans


_SPLIT_SUFFIX = re.compile(r"_\d+$")


def _clashing(naturals: Sequence[str]) -> set[str]:
    seen: dict[str, int] = {}
    for n in naturals:
        seen[n] = seen.get(n, 0) + 1
    out = {n for n, c in seen.items() if c > 1}
    for n in seen:
        stripped = n
        while _SPLIT_SUFFIX.search(stripped):  # run_000 may be episode 0 of "run"
            stripped = _SPLIT_SUFFIX.sub("", stripped)
            if stripped in seen:
                out.update((n, stripped))
    return out


def _clashes(prefix: str, taken: set[str]) -> bool:
    return bool(_clashing([prefix, *taken]) & {prefix}) or prefix in taken


def _common_parent(paths: Sequence[str]) -> Path | None:
    try:
        return Path(os.path.commonpath([str(Path(p).resolve().parent) for p in paths]))
    except ValueError:
        return None


def _relative(path: str, root: Path | None) -> str:
    p = Path(path).resolve()
    if root is not None:
        with contextlib.suppress(ValueError):
            return str(p.relative_to(root))
    return str(p)


def episode_key(recording: RecordingPlan, episode_id: str) -> str:
    if recording.prefix == recording.natural:
        return episode_id
    if episode_id.startswith(recording.natural):
        return recording.prefix + episode_id[len(recording.natural) :]
    return f"{recording.prefix}-{episode_id}"


def plan_shards(
    recordings: Sequence[RecordingPlan], counts: Sequence[int], per_shard: int
) -> list[ShardPlan]:
    """Pack recordings, in order, into shards of at most ``per_shard`` planned episodes."""
    shards: list[ShardPlan] = []
    group: list[RecordingPlan] = []
    total = 0
    for rec, n in zip(recordings, counts, strict=True):
        if group and total + n > per_shard:
            shards.append(ShardPlan(len(shards), tuple(group), total))
            group, total = [], 0
        group.append(rec)
        total += n
    if group:
        shards.append(ShardPlan(len(shards), tuple(group), total))
    return shards


def is_dataset(path: str) -> bool:
    from sketchify.episodes.lerobot import is_lerobot_root

    return is_lerobot_root(Path(path))


def dataset_episodes(path: str) -> int:
    """A LeRobot dataset's episodes, all of its metadata's (0 if unreadable: the worker says why)."""
    from sketchify.episodes.lerobot import LeRobotDataset

    try:
        return len(LeRobotDataset(Path(path)).episodes)
    except SketchifyError:
        return 0


def _cut_datasets(
    recordings: Sequence[RecordingPlan], counts: Sequence[int], per_shard: int
) -> tuple[list[RecordingPlan], list[int]]:
    """LeRobot datasets with more episodes than a shard holds, cut into shard-sized slices."""
    out: list[RecordingPlan] = []
    sizes: list[int] = []
    for rec, n in zip(recordings, counts, strict=True):
        if n <= per_shard or not is_dataset(rec.path):
            out.append(rec)
            sizes.append(n)
            continue
        for start in range(0, n, per_shard):
            stop = min(start + per_shard, n)
            out.append(dataclasses.replace(rec, episodes=(start, stop)))
            sizes.append(stop - start)
    return out, sizes


def count_episodes(path: str, pipeline: Pipeline) -> int:
    """Episodes in one recording for the plan (0 if it cannot be read: the worker reports it)."""
    from sketchify.episodes import inspect_recording

    try:
        info = inspect_recording(Path(path), pipeline)
    except Exception:  # reported with its reason when the shard's worker reads it
        return 0
    if info.get("error"):
        return 0
    return len(info.get("episodes") or [])


# ---------------------------------------------------------------------------------------------
# One shard (runs in a worker process, or in-process with one worker)

_STATE: dict[str, Any] = {}  # per-process: the translator, loaded once, and the progress queue


def _worker_init(settings: WorkerSettings, queue: Any) -> None:
    _die_with_parent()
    # The main process owns Ctrl-C: it stops the pool and removes temp files.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ["OMP_NUM_THREADS"] = str(settings.num_threads)
    import torch

    torch.set_num_threads(settings.num_threads)
    _STATE.clear()
    _STATE["queue"] = queue
    queue.put(("pid", os.getpid()))


def _die_with_parent() -> None:
    """Ask Linux to SIGKILL this worker when its parent dies (so a ``kill -9`` of the main
    process cannot leave workers writing into OUT behind a later ``--resume``)."""
    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(Exception):
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, signal.SIGKILL)
        if os.getppid() == 1:  # the parent died before prctl took effect
            os._exit(1)


def _translator(settings: WorkerSettings) -> Any:
    translator = _STATE.get("translator")
    if translator is None:
        from sketchify.translate import Translator

        translator = Translator.load(
            settings.translator,
            precision=settings.precision,
            device="cpu",
            batch_size=settings.batch_size,
            num_threads=settings.num_threads,
        )
        _STATE["translator"] = translator
    return translator


def _report(kind: str, value: int) -> None:
    queue = _STATE.get("queue")
    if queue is not None:
        queue.put((kind, value))
    callback = _STATE.get("callback")
    if callback is not None:
        callback(kind, value)


def relabel_shard(settings: WorkerSettings, shard: ShardPlan) -> ShardResult:
    """Read the shard's recordings, make every goal, write the shard atomically.

    Episodes are gathered across the shard's recordings into batches of ``batch_size`` (at
    fixed places in plan order, so the batches too are the same on every run) and their goal
    frames go through T together.
    """
    path = Path(settings.out) / shard.name
    failures: list[dict[str, Any]] = []
    written: set[str] = set()
    pending: list[tuple[RecordingPlan, str, Any]] = []

    def flush(writer: ShardWriter) -> None:
        for item in _make_samples(settings, pending):
            if isinstance(item, ShardSample) and item.key in written:
                source = (item.meta["source"] or [shard.name])[0]
                item = _failure(source, item.key, RelabelError("duplicate sample key"))
            if isinstance(item, ShardSample):
                writer.write(item)
                written.add(item.key)
                _report("episode", len(item))
            else:
                failures.append(item)
        pending.clear()

    with ShardWriter(path) as writer:
        for rec in shard.recordings:
            for ep in _read_episodes(rec, settings, failures):
                pending.append((rec, episode_key(rec, ep.id), ep))
                if len(pending) == settings.batch_size:
                    flush(writer)
        flush(writer)
    assert writer.info is not None
    entry = {
        **writer.info.to_dict(),
        "recordings": [r.label for r in shard.recordings],
        "failures": failures,
    }
    return ShardResult(entry=entry)


def _read_episodes(
    rec: RecordingPlan, settings: WorkerSettings, failures: list[dict[str, Any]]
) -> Iterable[Any]:
    """The recording's episodes, as the reader yields them (a LeRobot dataset streams its
    many episodes); a bad recording, or a bad episode of a split recording or a dataset,
    becomes a failure entry instead of stopping the shard."""
    from sketchify.episodes import open_episodes

    def on_error(_path: Path, err: BaseException) -> None:
        # a reader's per-episode failure (one LeRobot episode) names its episode
        failures.append(_failure(rec.path, getattr(err, "episode", None), err))

    try:
        if rec.episodes is not None:
            from sketchify.episodes.reader import stream_dataset

            yield from stream_dataset(Path(rec.path), settings.pipeline, on_error, rec.episodes)
        else:
            yield from open_episodes([Path(rec.path)], settings.pipeline, on_error=on_error)
    except Exception as err:  # a library error the reader did not wrap: still one bad input
        failures.append(_failure(rec.path, None, err))


def _failure(path: str, episode: str | None, err: BaseException) -> dict[str, Any]:
    # RecordingError carries the bare reason; the path has its own field.
    text = str(getattr(err, "reason", None) or err).strip()
    reason = text.splitlines()[0] if text else type(err).__name__
    if not isinstance(err, SketchifyError):
        reason = f"{type(err).__name__}: {reason}"
    return {"path": str(path), "episode": episode, "reason": reason}


def _make_samples(
    settings: WorkerSettings, batch: list[tuple[RecordingPlan, str, Any]]
) -> Iterable[ShardSample | dict[str, Any]]:
    """A sample (or a failure entry) per episode of ``batch``, in order; the goals that need T
    go through it in one call."""
    import cv2

    from sketchify.augment import choose_kind, make_goal, needs_translator

    pipe = settings.pipeline
    goals: list[tuple[RecordingPlan, str, Any, int, np.ndarray] | dict[str, Any]] = []
    for rec, key, ep in batch:
        try:
            index = ep.goal_index(pipe.goal.frame)
            goals.append((rec, key, ep, index, ep.frames[index].rgb(pipe.source.max_pixels)))
        except (SketchifyError, ValueError, cv2.error) as err:
            goals.append(_failure(rec.path, ep.id, err))
    wanted = [
        g
        for g in goals
        if not isinstance(g, dict)
        and needs_translator(choose_kind(settings.seed, g[1], pipe.goal.mix))
    ]
    sketches: dict[str, np.ndarray] = {}
    if wanted:
        lines = _translator(settings).translate([g[4] for g in wanted])  # list of (H, W) uint8
        sketches = {g[1]: s for g, s in zip(wanted, lines, strict=True)}
    for g in goals:
        if isinstance(g, dict):
            yield g
            continue
        rec, key, ep, index, goal_rgb = g
        try:
            goal = make_goal(
                goal_rgb, sketches.get(key), settings.seed, key, pipe.goal, pipe.augment
            )
            yield _sample(settings, key, ep, index, goal_rgb, goal)
        except (SketchifyError, ValueError, cv2.error) as err:
            yield _failure(rec.path, ep.id, err)


def _sample(
    settings: WorkerSettings, key: str, ep: Any, index: int, goal_rgb: np.ndarray, goal: Any
) -> ShardSample:
    out = settings.pipeline.output
    goal_frame = ep.frames[index]
    if goal_frame.format == "jpeg":
        goal_jpg = goal_frame.data  # the recording's bytes, untouched
    else:
        goal_jpg = _encode(goal_rgb, "jpeg", out.jpeg_quality)
    obs = tuple(_obs(frame, out.raw_format, out.jpeg_quality) for frame in ep.frames)
    h, w = goal_rgb.shape[:2]
    formats = sorted({f.format for f in ep.frames})
    image = {
        "topic": _image_topic(ep, settings.pipeline),
        "width": int(w),
        "height": int(h),
        "format": formats[0] if len(formats) == 1 else goal_frame.format,
        "stored_as": obs[index][0],
    }
    if "raw" in formats:
        image["raw_encoding"] = {"format": out.raw_format, "jpeg_quality": out.jpeg_quality}
    meta = {
        "version": META_VERSION,
        "id": key,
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
            "copied": goal_frame.format == "jpeg",
        },
        "seed": settings.seed,
        "pipeline": settings.pipeline.name,
        "translator_sha256": settings.translator_sha256,
        "episode_meta": jsonable(dict(ep.meta)),
    }
    return ShardSample(
        key=key,
        meta=meta,
        goal=goal_jpg,
        sketch=_encode(goal.image, "png", out.jpeg_quality),
        actions=np.ascontiguousarray(ep.actions, dtype=np.float32),
        timestamps=np.ascontiguousarray(ep.stamps_ns, dtype=np.int64),
        obs=obs,
        state=None if ep.state is None else np.ascontiguousarray(ep.state, dtype=np.float32),
    )


def _image_topic(ep: Any, pipeline: Pipeline) -> str | None:
    for name in ("image_topic", "topic"):
        value = ep.meta.get(name)
        if isinstance(value, str):
            return value
    return pipeline.source.image_topic


def _obs(frame: Any, raw_format: str, quality: int) -> tuple[str, bytes]:
    if frame.format == "jpeg":
        return "jpg", frame.data
    if frame.format == "png":
        return "png", frame.data
    return ("jpg" if raw_format == "jpeg" else "png"), _encode(frame.pixels, raw_format, quality)


def _encode(rgb: np.ndarray, fmt: str, quality: int) -> bytes:
    """uint8 (H, W, 3) RGB -> JPEG or PNG bytes (fixed parameters: same pixels, same bytes)."""
    import cv2

    bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    if fmt == "jpeg":
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    else:
        ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, _PNG_COMPRESSION])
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


# ---------------------------------------------------------------------------------------------
# The job (main process)


def relabel(config: RelabelConfig) -> RelabelSummary:
    """Run the whole job; see the module docstring for how it stays deterministic."""
    from sketchify.episodes import find_recordings

    started = time.monotonic()
    out = Path(config.out)
    _refuse_foreign(out, config)
    paths = [str(p) for p in find_recordings([Path(p) for p in config.inputs])]
    if not paths:
        raise RelabelError(f"{', '.join(config.inputs)}: no recordings found")
    recordings = recording_prefixes(paths)
    requested = worker_count(config)
    counts = _counts(recordings, config.pipeline, min(requested, len(paths)))
    recordings, counts = _cut_datasets(recordings, counts, config.shard_size)
    shards = plan_shards(recordings, counts, config.shard_size)
    workers = min(requested, len(shards))
    if workers > 1:
        _start_workers_early()
    translator = _load_main_translator(config, config.threads)
    settings = WorkerSettings(
        out=str(out),
        pipeline=config.pipeline,
        seed=config.seed,
        translator=config.translator,
        translator_sha256=translator["sha256"],
        precision=translator["precision"],
        batch_size=config.batch_size,
        num_threads=config.threads,
    )
    manifest = _new_manifest(config, settings, translator, paths)
    prepared = _prepare_out(out, config, manifest)
    manifest["planned_shards"] = len(shards)
    kept = _kept_entries(out, prepared, shards)
    _remove_unlisted(out, keep={e["name"] for e in kept.values()})
    manifest["shards"] = [kept[s.name] for s in shards if s.name in kept]
    write_manifest(out, manifest)
    todo = [s for s in shards if s.name not in kept]
    if kept:
        log.info("resuming: %d of %d shards verified, %d to do", len(kept), len(shards), len(todo))
    entries = dict(kept)
    bar = _progress(config, shards, kept)
    try:
        for result in _run(settings, todo, workers, bar, translator.get("object")):
            entries[result.entry["name"]] = result.entry
            manifest["shards"] = [entries[s.name] for s in shards if s.name in entries]
            write_manifest(out, manifest)
    except BaseException:
        _remove_temps(out)
        raise
    finally:
        if bar is not None:
            bar.close()
    return _finish(out, manifest, shards, entries, len(kept), started)


def _finish(
    out: Path,
    manifest: dict[str, Any],
    shards: list[ShardPlan],
    entries: dict[str, dict[str, Any]],
    reused: int,
    started: float,
) -> RelabelSummary:
    ordered = [entries[s.name] for s in shards]
    failures = [f for e in ordered for f in e["failures"]] + _duplicate_keys(out, ordered)
    manifest["shards"] = ordered
    manifest["complete"] = True
    manifest["totals"] = {
        "episodes": sum(e["episodes"] for e in ordered),
        "steps": sum(e["steps"] for e in ordered),
        "failures": len(failures),
    }
    write_failures(out, failures)
    write_manifest(out, manifest)
    return RelabelSummary(
        episodes=manifest["totals"]["episodes"],
        steps=manifest["totals"]["steps"],
        shards=len(ordered),
        failures=len(failures),
        seconds=time.monotonic() - started,
        reused_shards=reused,
    )


def _duplicate_keys(out: Path, entries: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Keys that two shards share (only possible when a recording's stem looks like another's
    split episode id, ``run`` + ``run_000``): reported, since a reader cannot tell them apart."""
    first: dict[str, str] = {}
    found = []
    for entry in entries:
        for key in entry["keys"]:
            if key in first:
                found.append({
                    "path": str(out / entry["name"]),
                    "episode": key,
                    "reason": f"duplicate sample key, also in {first[key]}",
                })  # fmt: skip
            else:
                first.setdefault(key, entry["name"])
    return found


def _load_main_translator(config: RelabelConfig, threads: int) -> dict[str, Any]:
    """Load T once here: a bad checkpoint fails before any work, and its sha256 and resolved
    precision go into the manifest. With one worker this instance does the work too."""
    from sketchify.augment import needs_translator

    if not any(needs_translator(k) for k, p in config.pipeline.goal.mix.items() if p > 0):
        return {"path": config.translator, "sha256": None, "precision": "fp32", "config": {}}
    from sketchify.translate import Translator

    t = Translator.load(
        config.translator,
        precision=config.precision,
        device="cpu",
        batch_size=config.batch_size,
        num_threads=threads,
    )
    return {
        "path": config.translator,
        "sha256": t.sha256,
        "precision": t.precision,  # resolved (never "auto"): workers run exactly this
        "config": jsonable(dict(getattr(t, "config", {}) or {})),
        "object": t,
    }


def _new_manifest(
    config: RelabelConfig, settings: WorkerSettings, translator: Mapping[str, Any], paths: list[str]
) -> dict[str, Any]:
    translator_entry = {
        "path": translator["path"] if translator["path"] is not None else BUNDLED_TRANSLATOR,
        "sha256": translator["sha256"],
        "config": translator["config"],
    }
    return {
        "version": MANIFEST_VERSION,
        "tool": f"sketchify {__version__}",
        "config": {
            "pipeline": config.pipeline.to_dict(),
            "seed": config.seed,
            "episodes_per_shard": config.shard_size,
            "precision": settings.precision,
            "batch_size": config.batch_size,
            "threads": config.threads,
            "translator": translator_entry,
        },
        "seed": config.seed,
        "translator": translator_entry,
        "inputs": paths,
        "planned_shards": 0,
        "complete": False,
        "shards": [],
    }


def _counts(recordings: Sequence[RecordingPlan], pipeline: Pipeline, workers: int) -> list[int]:
    if pipeline.episodes.split == "file":
        # One episode per recording by definition; a LeRobot dataset's count is in its metadata.
        return [dataset_episodes(r.path) if is_dataset(r.path) else 1 for r in recordings]
    paths = [r.path for r in recordings]
    if workers == 1 or len(paths) < 2:
        return [count_episodes(p, pipeline) for p in paths]
    ctx = _mp_context()
    with ctx.Pool(workers, initializer=_die_with_parent) as pool:
        return pool.starmap(count_episodes, [(p, pipeline) for p in paths])


def _start_workers_early() -> None:
    """Start the forkserver now, so that its imports (torch: seconds) overlap the main process's
    own translator load instead of following it."""
    ctx = _mp_context()
    if ctx.get_start_method() == "forkserver":
        from multiprocessing import forkserver

        forkserver.ensure_running()


def _mp_context():
    # Never fork a process that may hold torch's thread pools: workers come from a forkserver
    # (a fresh process that has imported torch and our modules but run nothing, so each worker
    # starts without paying for the imports again), or are spawned where there is none.
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(
        ["sketchify.relabel", "sketchify.episodes", "sketchify.augment", "torch"]
    )
    return ctx


# ---------------------------------------------------------------------------------------------
# OUT: refuse foreign files, resume, overwrite


def _is_ours(name: str) -> bool:
    base = name.removesuffix(TMP_SUFFIX)
    return base in (MANIFEST_NAME, FAILURES_NAME) or bool(_SHARD_FILE.match(base))


def _refuse_foreign(out: Path, config: RelabelConfig) -> None:
    if out.exists() and not out.is_dir():
        raise RelabelError(f"{out}: exists and is not a directory")
    if not out.exists() or config.overwrite:
        return
    foreign = sorted(p.name for p in out.iterdir() if not _is_ours(p.name))
    if foreign:
        raise RelabelError(
            f"{out}: holds files that are not relabel output ({foreign[0]}"
            f"{', ...' if len(foreign) > 1 else ''}); choose an empty OUT or pass --overwrite"
        )


def _prepare_out(
    out: Path, config: RelabelConfig, manifest: dict[str, Any]
) -> dict[str, Any] | None:
    """Check OUT; return the old manifest to resume from (None: start afresh)."""
    _refuse_foreign(out, config)
    out.mkdir(parents=True, exist_ok=True)
    ours = [p.name for p in out.iterdir() if _is_ours(p.name)]
    if not ours:
        return None
    if config.overwrite:
        _remove_unlisted(out, keep=set())
        for name in (MANIFEST_NAME, FAILURES_NAME):
            with contextlib.suppress(FileNotFoundError):
                (out / name).unlink()
        return None
    if not config.resume:
        raise RelabelError(
            f"{out}: holds an earlier relabel output; pass --resume to finish it or --overwrite "
            "to replace it"
        )
    try:
        old = read_manifest(out)
    except SketchifyError:
        return None  # killed before the first manifest was written: nothing can be trusted
    for key in ("config", "inputs"):
        if old.get(key) != manifest[key]:
            raise RelabelError(
                f"{out / MANIFEST_NAME}: made with different {key} ({_first_difference(old.get(key), manifest[key])}); "
                "pass --overwrite to start again"
            )
    return old


def _first_difference(a: Any, b: Any, where: str = "") -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if a.get(k) != b.get(k):
                return _first_difference(a.get(k), b.get(k), f"{where}.{k}" if where else k)
    return f"{where or 'value'}: {a!r} -> {b!r}"


def _kept_entries(
    out: Path, old: dict[str, Any] | None, shards: list[ShardPlan]
) -> dict[str, dict[str, Any]]:
    """Manifest entries of shards that exist with the listed sha256 and the same plan."""
    if old is None:
        return {}
    planned = {s.name: [r.label for r in s.recordings] for s in shards}
    kept = {}
    for entry in old["shards"]:
        name = entry["name"]
        path = out / name
        if planned.get(name) != entry["recordings"] or not path.is_file():
            continue
        if path.stat().st_size == entry["bytes"] and sha256_file(path) == entry["sha256"]:
            kept[name] = entry
        else:
            log.warning("%s: damaged (sha256 differs from the manifest); redoing it", path)
    return kept


def _remove_unlisted(out: Path, keep: set[str]) -> None:
    """Remove temp files and shard files not in ``keep`` (they are redone from scratch)."""
    removed = False
    for p in sorted(out.iterdir()):
        if (p.name.endswith(TMP_SUFFIX) and _is_ours(p.name)) or (
            _SHARD_FILE.match(p.name) and p.name not in keep
        ):
            p.unlink()
            removed = True
    if removed:
        fsync_dir(out)


def _remove_temps(out: Path) -> None:
    with contextlib.suppress(OSError):
        for p in out.iterdir():
            if p.name.endswith(TMP_SUFFIX) and _is_ours(p.name):
                with contextlib.suppress(OSError):
                    p.unlink()


# ---------------------------------------------------------------------------------------------
# Running shards: in-process with one worker, else a pool of spawned processes


def _progress(config: RelabelConfig, shards: list[ShardPlan], kept: Mapping[str, Any]):
    if not config.progress:
        return None
    from tqdm import tqdm

    bar = tqdm(
        total=sum(s.episodes for s in shards),
        unit="ep",
        desc="relabel",
        file=sys.stderr,
        dynamic_ncols=True,
    )
    bar.update(sum(e["episodes"] for e in kept.values()))
    bar.frames = 0  # type: ignore[attr-defined]
    bar.t0 = time.monotonic()  # type: ignore[attr-defined]
    return bar


def _on_progress(bar: Any, kind: str, value: int) -> None:
    if bar is None or kind != "episode":
        return
    bar.frames += value
    rate = bar.frames / max(time.monotonic() - bar.t0, 1e-9)
    bar.set_postfix_str(f"{rate:.0f} frames/s", refresh=False)
    bar.update(1)


def _run(
    settings: WorkerSettings,
    todo: list[ShardPlan],
    workers: int,
    bar: Any,
    translator: Any,
) -> Iterable[ShardResult]:
    if not todo:
        return
    if workers == 1:
        _STATE.clear()
        if translator is not None:
            _STATE["translator"] = translator
        _STATE["callback"] = lambda kind, value: _on_progress(bar, kind, value)
        try:
            for shard in todo:
                yield relabel_shard(settings, shard)
        finally:
            _STATE.clear()
        return
    yield from _run_pool(settings, todo, workers, bar)


def _run_pool(
    settings: WorkerSettings, todo: list[ShardPlan], workers: int, bar: Any
) -> Iterable[ShardResult]:
    ctx = _mp_context()
    queue = ctx.Queue()
    pool = ctx.Pool(min(workers, len(todo)), initializer=_worker_init, initargs=(settings, queue))
    pids: set[int] = set()
    try:
        pending = pool.imap_unordered(_pool_task, [(settings, s) for s in todo])
        remaining = len(todo)
        while remaining:
            _drain(queue, bar, pids)
            try:
                result = pending.next(timeout=0.2)
            except multiprocessing.TimeoutError:
                _check_alive(pids)
                continue
            remaining -= 1
            _drain(queue, bar, pids)
            yield result
        pool.close()
        pool.join()
    except BaseException:
        pool.terminate()  # kills the workers; their temp files are removed by the caller
        pool.join()
        raise
    finally:
        _drain(queue, bar, pids)
        queue.close()


def _check_alive(pids: set[int]) -> None:
    """A worker that dies mid-task (killed, out of memory) loses its task: multiprocessing.Pool
    would wait for it forever, so stop with an error instead (--resume redoes the shard)."""
    for pid in pids:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            raise RelabelError(
                f"worker process {pid} died (killed, or out of memory?); rerun with --resume"
            ) from None
        except PermissionError:  # pragma: no cover - the pid was reused by another user
            pass


def _pool_task(args: tuple[WorkerSettings, ShardPlan]) -> ShardResult:
    return relabel_shard(*args)


def _drain(queue: Any, bar: Any, pids: set[int]) -> None:
    import queue as queue_mod

    while True:
        try:
            kind, value = queue.get_nowait()
        except (queue_mod.Empty, OSError, ValueError):
            return
        if kind == "pid":
            pids.add(value)
        else:
            _on_progress(bar, kind, value)


def parse_mix(text: str) -> dict[str, float]:
    """``"line=0.4,color=0.2,sobel=0.2,image=0.2"`` -> dict (validated later by GoalConfig)."""
    mix: dict[str, float] = {}
    for part in text.split(","):
        name, sep, value = part.partition("=")
        name = name.strip()
        if not sep or not name:
            raise RelabelError(f"--goal-mix {text!r}: expected kind=weight[,kind=weight...]")
        try:
            mix[name] = float(value)
        except ValueError:
            raise RelabelError(f"--goal-mix {text!r}: {value.strip()!r} is not a number") from None
    return mix


__all__ = [
    "RelabelConfig",
    "RelabelError",
    "RelabelSummary",
    "parse_mix",
    "plan_shards",
    "recording_prefixes",
    "relabel",
    "relabel_shard",
]
