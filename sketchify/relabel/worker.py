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

from sketchify.episodes.model import Episode
from sketchify.errors import SketchifyError
from sketchify.pipeline import Pipeline
from sketchify.relabel.errors import RelabelError
from sketchify.relabel.plan import PartPlan, RecordingPlan, episode_key
from sketchify.relabel.samples import Failure, GoalFrame, goal_frame, sample_head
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
    from sketchify.shards.writer import sha256_file
    from sketchify.translate.configs import (
        DEFAULT_CHECKPOINT,
        GeneratorConfig,
        describe_checkpoint,
        translatable,
    )
    from sketchify.translate.precisions import resolve_translator_precision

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
    workers started); it is used up.
    """
    out = Path(settings.out)
    shard = out / shard_name(part.shard)
    failures: list[Failure] = []
    batch = settings.translator.batch_size if settings.translator is not None else 8
    pending: list[tuple[RecordingPlan, Episode]] = []
    if read_ahead is not None:
        episodes = _replay(part, read_ahead, failures)
    else:
        episodes = ((rec, ep) for rec in part.recordings for ep in read_episodes(rec, settings.pipeline, failures))
    with PartWriter(out / part_name(shard.name, part.index), shard) as writer:
        for rec, ep in episodes:
            pending.append((rec, ep))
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
    )


# A part read ahead: its episodes (recording index, episode) and read failures, in the order
# the reader gave them, so that replaying it appends failures exactly where reading would.
ReadEvent = tuple[int, Episode] | Failure


def read_part(part: PartPlan, pipeline: Pipeline) -> list[ReadEvent]:
    """What ``run_part`` reads for ``part``, frames in memory (for small recordings only)."""
    events: list[ReadEvent] = []
    failures: list[Failure] = []
    for k, rec in enumerate(part.recordings):
        for ep in read_episodes(rec, pipeline, failures, spill=False):
            events.extend(failures)  # those met before this episode was yielded
            failures.clear()
            events.append((k, ep))
        events.extend(failures)
        failures.clear()
    return events


def _replay(part: PartPlan, path: str, failures: list[Failure]) -> Iterator[tuple[RecordingPlan, Episode]]:
    with open(path, "rb") as f:
        events: list[ReadEvent] = pickle.load(f)  # written by this job's main process
    os.unlink(path)
    for event in events:
        if isinstance(event, Failure):
            failures.append(event)
        else:
            yield part.recordings[event[0]], event[1]


def _peak_rss_kb() -> int:
    try:
        import resource
    except ImportError:  # pragma: no cover - not POSIX
        return 0
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)  # KiB on Linux


def _write_batch(
    settings: WorkerSettings,
    pending: list[tuple[RecordingPlan, Episode]],
    writer: PartWriter,
    failures: list[Failure],
) -> None:
    """A sample (or a failure) per episode of ``pending``, in order; the goals that need T go
    through it in one call."""
    import cv2

    from sketchify.relabel.augment import choose_kind, make_goal, needs_translator

    pipe, seed = settings.pipeline, settings.seed
    goals: list[GoalFrame] = []
    for rec, ep in pending:
        key = episode_key(rec, ep.id)
        if key in writer.keys or any(g.key == key for g in goals):
            failures.append(Failure(rec.path, ep.id, f"duplicate sample key {key!r}"))
            continue
        try:
            goals.append(goal_frame(rec.path, key, ep, pipe))
        except (SketchifyError, ValueError, cv2.error) as err:
            failures.append(Failure.of(rec.path, ep.id, err))
    pending.clear()
    wanted = [g for g in goals if needs_translator(choose_kind(seed, g.key, pipe.goal.mix))]
    sketches = {}
    if wanted:
        assert settings.translator is not None, "a goal needs T but the job loaded none"
        t = load_translator(settings.translator)
        if t.sha256 != settings.translator_sha256:  # described from its header, loaded later
            raise RelabelError(f"{t.checkpoint.path}: translator changed while relabelling; rerun")
        lines = t.translate([g.rgb for g in wanted])
        sketches = {g.key: s for g, s in zip(wanted, lines, strict=True)}  # (H, W) uint8
    for g in goals:
        try:
            goal = make_goal(g.rgb, sketches.get(g.key), seed, g.key, pipe.goal, pipe.augment)
            head = sample_head(g, goal, pipe, seed, settings.translator_sha256)
        except (SketchifyError, ValueError, cv2.error) as err:
            failures.append(Failure.of(g.path, g.episode.id, err))
            continue
        writer.write(head)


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
