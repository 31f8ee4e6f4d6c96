"""What runs in a worker process (any engine): load T once, relabel one part.

torch is imported here only, when the first part that needs T runs (or ``load_translator`` is
called at worker start), never in a process that does not run T.
"""

from __future__ import annotations

import dataclasses
import os
import pickle
import socket
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sketchify.episodes.model import Episode
from sketchify.errors import SketchifyError
from sketchify.pipeline import Pipeline
from sketchify.relabel.errors import RelabelError
from sketchify.relabel.plan import PartPlan, RecordingPlan, episode_key
from sketchify.relabel.samples import Failure, GoalFrame, SampleHead, goal_frame, sample_head
from sketchify.relabel.shard_writer import PartResult, PartWriter, part_name
from sketchify.shards import shard_name

if TYPE_CHECKING:
    from sketchify.translate import Translator


@dataclass(frozen=True)
class TranslatorSpec:
    """How to load T (picklable; the key of the per-process cache)."""

    path: str | None  # None: the bundled default
    precision: str  # as asked ("auto" resolves where T runs) or as resolved
    batch_size: int
    threads: int
    device: str = "cpu"


@dataclass(frozen=True)
class TranslatorInfo:
    """What the manifest records of T: its file's sha256 and the precision it runs at."""

    sha256: str | None
    precision: str
    config: dict[str, Any]


@dataclass(frozen=True)
class WorkerSettings:
    """What a worker needs for any part (picklable: it crosses to other processes)."""

    out: str
    pipeline: Pipeline
    seed: int
    translator: TranslatorSpec | None  # None: no goal kind of the mix needs T
    translator_sha256: str | None


_TRANSLATORS: dict[TranslatorSpec, Translator] = {}  # per process: loaded once


def load_translator(spec: TranslatorSpec) -> Translator:
    t = _TRANSLATORS.get(spec)
    if t is None:
        os.environ.setdefault("OMP_NUM_THREADS", str(spec.threads))
        from sketchify.translate import Translator

        t = Translator.load(
            spec.path,
            precision=spec.precision,
            device=spec.device,
            batch_size=spec.batch_size,
            num_threads=spec.threads,
        )
        _TRANSLATORS[spec] = t
        # parts name the precision as resolved: the same instance serves them
        _TRANSLATORS[dataclasses.replace(spec, precision=t.precision)] = t
    return t


def header_info(spec: TranslatorSpec) -> TranslatorInfo | None:
    """What ``describe_translator`` says, from the checkpoint's safetensors header alone: no
    torch, no weights (None where only loading T can tell: legacy files, bare weights, a header
    T would refuse). A job run in-process then imports torch only if one of its goals needs T."""
    from sketchify.hardware import resolve_translator_precision
    from sketchify.shards.writer import sha256_file
    from sketchify.translate.configs import (
        DEFAULT_CHECKPOINT,
        GeneratorConfig,
        describe_checkpoint,
        translatable,
    )

    path = Path(spec.path) if spec.path is not None else DEFAULT_CHECKPOINT
    config = describe_checkpoint(path) if path.is_file() else None
    if config is None:
        return None
    if translatable(GeneratorConfig.from_dict(config["generator"]), config["preprocess"]["load_size"]):
        return None  # Translator refuses it: let the load say why
    try:
        precision = resolve_translator_precision(spec.precision, spec.device)
    except ValueError:
        return None
    config["inference"] = {"precision": precision, "device": spec.device}
    from sketchify.relabel.samples import jsonable

    return TranslatorInfo(sha256_file(path), precision, jsonable(config))


def describe_translator(spec: TranslatorSpec | None) -> TranslatorInfo:
    """Load T here (a bad checkpoint fails before any work) and say what it is."""
    if spec is None:
        return TranslatorInfo(sha256=None, precision="fp32", config={})
    from sketchify.relabel.samples import jsonable

    t = load_translator(spec)
    # resolved ("auto" never reaches the manifest): every part then runs exactly this
    return TranslatorInfo(t.sha256, t.precision, jsonable(dict(t.config or {})))


def run_part(settings: WorkerSettings, part: PartPlan, read_ahead: str | None = None) -> PartResult:
    """Read the part's recordings, make every goal, write the part's tar fragment.

    Episodes go through T in batches of ``batch_size`` at fixed places in plan order, so the
    batches too are the same on every run, on every engine. ``read_ahead``: a file of
    ``read_part``'s, the part already read (by the local engine's main process while the
    workers started), with the samples of its goals that need no T already made; it is used up.
    """
    out = Path(settings.out)
    shard = out / shard_name(part.shard)
    failures: list[Failure] = []
    batch = settings.translator.batch_size if settings.translator is not None else 8
    pending: list[tuple[RecordingPlan, Episode, Made | None]] = []
    if read_ahead is not None:
        episodes = _replay(part, read_ahead, failures)
    else:
        episodes = (
            (rec, ep, None) for rec in part.recordings for ep in read_episodes(rec, settings.pipeline, failures)
        )
    with PartWriter(out / part_name(shard.name, part.index), shard) as writer:
        for episode in episodes:
            pending.append(episode)
            if len(pending) == batch:
                _write_batch(settings, pending, writer, failures)
        _write_batch(settings, pending, writer, failures)
    return PartResult(
        shard=part.shard,
        index=part.index,
        keys=tuple(writer.keys),
        steps=writer.steps,
        failures=tuple(failures),
        pid=os.getpid(),
        host=socket.gethostname(),
        peak_rss_kb=_peak_rss_kb(),
        dropped_no_frame=writer.dropped_no_frame,
    )


# What was made of an episode before T ran: its sample, or the failure to make it.
Made = SampleHead | Failure


@dataclass(frozen=True)
class ReadAhead:
    """A part read ahead: its episodes (recording index, episode, the sample made of it if its
    goal needs no T) and read failures, in the order the reader gave them, so that replaying it
    appends failures exactly where reading would. The samples' ``translator_sha256`` is left
    for the worker to fill in (T is described after the read-ahead)."""

    events: list[tuple[int, Episode, Made | None] | Failure]


def read_part(part: PartPlan, pipeline: Pipeline, seed: int) -> ReadAhead:
    """What ``run_part`` reads for ``part``, frames in memory (for small recordings only), and
    the samples of the goals that need no T: all of a part's work that can be done before torch
    is imported."""
    events: list[tuple[int, Episode, Made | None] | Failure] = []
    failures: list[Failure] = []
    for k, rec in enumerate(part.recordings):
        for ep in read_episodes(rec, pipeline, failures, spill=False):
            events.extend(failures)  # those met before this episode was yielded
            failures.clear()
            events.append((k, ep, _make_without_t(rec, ep, pipeline, seed)))
        events.extend(failures)
        failures.clear()
    return ReadAhead(events)


def _make_without_t(rec: RecordingPlan, ep: Episode, pipeline: Pipeline, seed: int) -> Made | None:
    """The sample of an episode whose goal needs no T (None: it does, or its goal frame fails,
    which the worker reports in its place)."""
    from sketchify.goals.augment import choose_kind, needs_translator

    key = episode_key(rec, ep.id)
    if needs_translator(choose_kind(seed, key, pipeline.goal.mix)):
        return None
    try:
        g = goal_frame(rec.path, key, ep, pipeline)
    except _goal_errors():
        return None
    return _make(g, None, pipeline, seed, None)


def _replay(part: PartPlan, path: str, failures: list[Failure]) -> Iterator[tuple[RecordingPlan, Episode, Made | None]]:
    with open(path, "rb") as f:
        ahead: ReadAhead = pickle.load(f)  # written by this job's main process
    os.unlink(path)
    for event in ahead.events:
        if isinstance(event, Failure):
            failures.append(event)
        else:
            yield part.recordings[event[0]], event[1], event[2]


def _peak_rss_kb() -> int:
    try:
        import resource
    except ImportError:  # pragma: no cover - not POSIX
        return 0
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)  # KiB on Linux


def _write_batch(
    settings: WorkerSettings,
    pending: list[tuple[RecordingPlan, Episode, Made | None]],
    writer: PartWriter,
    failures: list[Failure],
) -> None:
    """A sample (or a failure) per episode of ``pending``, in order; the goals that need T go
    through it in one call. An episode read ahead may come with its sample made (its goal needs
    no T): it is used as made, so both ways give the same bytes and failures."""
    from sketchify.goals.augment import choose_kind, needs_translator

    pipe, seed = settings.pipeline, settings.seed
    goals: list[tuple[str, GoalFrame | None, Made | None]] = []  # key, goal frame or made
    for rec, ep, made in pending:
        key = episode_key(rec, ep.id)
        if key in writer.keys or any(k == key for k, _, _ in goals):
            failures.append(Failure(rec.path, ep.id, f"duplicate sample key {key!r}"))
            continue
        if made is not None:  # its goal frame was made: it decodes
            goals.append((key, None, made))
            continue
        try:
            goals.append((key, goal_frame(rec.path, key, ep, pipe), None))
        except _goal_errors() as err:
            failures.append(Failure.of(rec.path, ep.id, err))
    pending.clear()
    wanted = [g for _, g, _ in goals if g is not None and needs_translator(choose_kind(seed, g.key, pipe.goal.mix))]
    sketches = {}
    if wanted:
        assert settings.translator is not None, "a goal needs T but the job loaded none"
        t = load_translator(settings.translator)
        if t.sha256 != settings.translator_sha256:  # described from its header, loaded later
            raise RelabelError(f"{t.checkpoint.path}: translator changed while relabelling; rerun")
        lines = t.translate([g.rgb for g in wanted])
        sketches = {g.key: s for g, s in zip(wanted, lines, strict=True)}  # (H, W) uint8
    sha = settings.translator_sha256
    for key, g, made in goals:
        if made is None:
            assert g is not None
            made = _make(g, sketches.get(key), pipe, seed, sha)
        elif isinstance(made, SampleHead):  # made before T was described
            made = dataclasses.replace(made, meta={**made.meta, "translator_sha256": sha})
        if isinstance(made, Failure):
            failures.append(made)
        else:
            writer.write(made)


def _goal_errors() -> tuple[type[Exception], ...]:
    """What a bad episode's goal raises (decoding it, A, encoding): a failure entry, not a crash."""
    import cv2  # here, not at import: a process that only plans never loads OpenCV

    return SketchifyError, ValueError, cv2.error


def _make(g: GoalFrame, sketch: np.ndarray | None, pipe: Pipeline, seed: int, sha: str | None) -> Made:
    """A(goal) and the sample around it, or the failure to make them."""
    from sketchify.goals.augment import make_goal

    try:
        goal = make_goal(g.rgb, sketch, seed, g.key, pipe.goal, pipe.augment)
        return sample_head(g, goal, pipe, seed, sha)
    except _goal_errors() as err:
        return Failure.of(g.path, g.episode.id, err)


def read_episodes(
    rec: RecordingPlan, pipeline: Pipeline, failures: list[Failure], spill: bool = True
) -> Iterator[Episode]:
    """The recording's episodes, as the reader yields them (a LeRobot dataset streams its
    many episodes); a bad recording, or a bad episode of a split recording or a dataset,
    becomes a failure entry instead of stopping the part."""
    from sketchify.episodes import open_episodes

    def on_error(_path: Path, err: BaseException) -> None:
        # a reader's per-episode failure (one LeRobot episode) names its episode
        failures.append(Failure.of(rec.path, getattr(err, "episode", None), err))

    try:
        if rec.episodes is not None:
            from sketchify.episodes.reader import stream_dataset

            yield from stream_dataset(Path(rec.path), pipeline, on_error, rec.episodes)
        else:
            # frames wait in a temporary file, not in memory: a long recording does not grow
            # the worker (docs/relabel.md, "Memory")
            yield from open_episodes([Path(rec.path)], pipeline, on_error=on_error, spill_frames=spill)
    except Exception as err:  # a library error the reader did not wrap: still one bad input
        failures.append(Failure.of(rec.path, None, err))
