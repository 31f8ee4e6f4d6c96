"""The job (main process): plan, prepare OUT, run the parts on an engine, join them into shards.

Order of events, so that start-up overlaps planning: the engine starts its workers (they import
torch and load T) while this process plans from indexes and fingerprints the inputs; then the
engine's ``describe()`` says what T is, the manifest is written, and the parts are sent in plan
order. A shard is joined as soon as all its parts are back, and the manifest is rewritten after
each shard; ``failures.jsonl`` is the shards' failures in shard order, so it is deterministic.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sketchify import __version__
from sketchify.pipeline import camera_name
from sketchify.relabel.config import RelabelConfig, worker_count
from sketchify.relabel.engines import Engine, make_engine
from sketchify.relabel.errors import RelabelError
from sketchify.relabel.outdir import (
    ManifestJournal,
    changed_recordings,
    kept_entries,
    prepare_out,
    refuse_foreign,
    remove_temps,
    remove_unlisted,
)
from sketchify.relabel.plan import ShardPlan, find_inputs, known_parts, make_plan
from sketchify.relabel.shard_writer import PartResult, assemble_shard
from sketchify.relabel.worker import TranslatorInfo, TranslatorSpec, WorkerSettings
from sketchify.shards.manifest import (
    BUNDLED_TRANSLATOR,
    MANIFEST_NAME,
    MANIFEST_VERSION,
    input_entry,
    write_failures,
    write_manifest,
)

log = logging.getLogger("sketchify")


@dataclass(frozen=True)
class RelabelSummary:
    episodes: int
    steps: int
    shards: int
    failures: int
    seconds: float
    reused_shards: int
    workers: frozenset[tuple[str, int]] = frozenset()  # (host, pid) of the processes that ran parts
    peak_rss_kb: int = 0  # the largest peak RSS of those processes
    dropped_no_frame: int = 0  # trailing rows of short videos, left out of their samples

    @property
    def exit_code(self) -> int:
        return 3 if self.failures else 0

    def line(self) -> str:
        reused = f" ({self.reused_shards} reused)" if self.reused_shards else ""
        dropped = f"; {self.dropped_no_frame} rows without a video frame dropped" if self.dropped_no_frame else ""
        return (
            f"relabelled {self.episodes} episodes, {self.steps} steps into {self.shards} shards"
            f"{reused}; {self.failures} failures{dropped}; {self.seconds:.1f} s"
        )


def translator_spec(config: RelabelConfig) -> TranslatorSpec | None:
    if not config.needs_translator:
        return None
    return TranslatorSpec(config.translator, config.precision, config.batch_size, config.threads)


def relabel(config: RelabelConfig) -> RelabelSummary:
    """Run the whole job; see the package docstring for how it stays deterministic."""
    started = time.monotonic()
    out = Path(config.out)
    refuse_foreign(out, config)
    spec = translator_spec(config)
    recordings = find_inputs(config.inputs, config.pipeline)  # names only: no file is opened
    if not recordings:
        raise RelabelError(f"{', '.join(config.inputs)}: no recordings found")
    workers = worker_count(config)
    parts = known_parts(recordings, config.pipeline, config.shard_size, config.batch_size)
    if config.engine == "local" and parts is not None:
        workers = min(workers, parts)  # a one-episode job runs in-process
    engine = make_engine(config.engine, spec, workers, config.address)  # workers start now
    try:
        shards = make_plan(recordings, config.pipeline, config.shard_size, config.batch_size)
        inputs = _inputs(shards)
        if not (out / MANIFEST_NAME).exists():  # a fresh run: every part is to do
            engine.read_ahead(config.pipeline, config.seed, [p for s in shards for p in s.parts])
        info = engine.describe()
        return _run(config, engine, shards, inputs, info, started)
    finally:
        engine.close()


def _inputs(shards: Sequence[ShardPlan]) -> list[dict[str, Any]]:
    paths = dict.fromkeys(r.path for s in shards for r in s.recordings)  # a cut dataset once
    return [input_entry(p) for p in paths]


def _run(
    config: RelabelConfig,
    engine: Engine,
    shards: list[ShardPlan],
    inputs: list[dict[str, Any]],
    info: TranslatorInfo,
    started: float,
) -> RelabelSummary:
    out = Path(config.out)
    spec = engine.spec
    if spec is not None:  # every part runs T exactly as described, on every worker
        spec = TranslatorSpec(spec.path, info.precision, spec.batch_size, spec.threads, spec.device)
    settings = WorkerSettings(str(out), config.pipeline, config.seed, spec, info.sha256)
    manifest = _new_manifest(config, info, inputs)
    old = prepare_out(out, config, manifest)
    manifest["planned_shards"] = len(shards)
    changed = changed_recordings(old, inputs) if old is not None else {}
    kept = kept_entries(out, old, shards, changed)
    remove_unlisted(out, keep=set(kept))
    manifest["shards"] = [kept[s.name] for s in shards if s.name in kept]
    journal = ManifestJournal(out)
    journal.write(manifest)  # validated once, when complete (_finish)
    todo = [s for s in shards if s.name not in kept]
    if kept:
        log.info("resuming: %d of %d shards verified, %d to do", len(kept), len(shards), len(todo))
    entries = dict(kept)
    bar = _progress(config, shards, kept)
    ran: dict[tuple[str, int], int] = {}
    try:
        for entry in _shards(engine, settings, todo, bar, ran):
            entries[entry["name"]] = entry
            manifest["shards"] = [entries[s.name] for s in shards if s.name in entries]
            journal.write(manifest)
    except BaseException:
        engine.close()  # stop the workers before their temp files go
        remove_temps(out)
        raise
    finally:
        if bar is not None:
            bar.close()
    return _finish(out, manifest, shards, entries, len(kept), started, ran)


def _shards(
    engine: Engine,
    settings: WorkerSettings,
    todo: list[ShardPlan],
    bar: Any,
    ran: dict[tuple[str, int], int],
):
    """Manifest entries of the shards of ``todo``, each as soon as all its parts are back."""
    out = Path(settings.out)
    parts = [p for s in todo for p in s.parts]
    waiting: dict[int, dict[int, PartResult]] = {s.index: {} for s in todo}
    by_index = {s.index: s for s in todo}
    for shard in todo:  # a shard planned empty has no part to wait for
        if not shard.parts:
            yield assemble_shard(out, shard.name, shard.labels, [])
    for result in engine.run(settings, parts):
        worker = (result.host, result.pid)
        ran[worker] = max(ran.get(worker, 0), result.peak_rss_kb)
        if bar is not None:
            bar.update(len(result.keys) + sum(1 for f in result.failures if f.episode is None))
        got = waiting[result.shard]
        got[result.index] = result
        shard = by_index[result.shard]
        if len(got) == len(shard.parts):
            yield assemble_shard(out, shard.name, shard.labels, [got[k] for k in sorted(got)])


def _finish(
    out: Path,
    manifest: dict[str, Any],
    shards: list[ShardPlan],
    entries: Mapping[str, dict[str, Any]],
    reused: int,
    started: float,
    ran: Mapping[tuple[str, int], int],
) -> RelabelSummary:
    # Attempt files of parts whose task died mid-write (a lost Ray node): their parts were
    # redone under attempt names of their own (shard_writer.py), so nothing else needs them.
    remove_temps(out)
    ordered = [entries[s.name] for s in shards]
    failures = [f for e in ordered for f in e["failures"]] + _duplicate_keys(out, ordered)
    manifest["shards"] = ordered
    manifest["complete"] = True
    manifest["totals"] = {
        "episodes": sum(e["episodes"] for e in ordered),
        "steps": sum(e["steps"] for e in ordered),
        "failures": len(failures),
    }
    dropped = sum(int(e.get("dropped_no_frame", 0)) for e in ordered)
    if dropped:
        manifest["totals"]["dropped_no_frame"] = dropped
    write_failures(out, failures)
    write_manifest(out, manifest)
    return RelabelSummary(
        episodes=manifest["totals"]["episodes"],
        steps=manifest["totals"]["steps"],
        shards=len(ordered),
        failures=len(failures),
        seconds=time.monotonic() - started,
        reused_shards=reused,
        workers=frozenset(ran),
        peak_rss_kb=max(ran.values(), default=0),
        dropped_no_frame=dropped,
    )


def _duplicate_keys(out: Path, entries: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Keys that two shards share (a reader cannot tell them apart): reported. The plan refuses
    the clashes it can foresee; this catches the rest (a reader's ids that still coincide)."""
    first: dict[str, str] = {}
    found = []
    for entry in entries:
        for key in entry["keys"]:
            if key in first and first[key] != entry["name"]:
                found.append({
                    "path": str(out / entry["name"]),
                    "episode": key,
                    "reason": f"duplicate sample key, also in {first[key]}",
                })  # fmt: skip
            else:
                first.setdefault(key, entry["name"])
    return found


def _new_manifest(
    config: RelabelConfig, info: TranslatorInfo, inputs: list[dict[str, Any]]
) -> dict[str, Any]:
    translator_entry = {
        "path": config.translator if config.translator is not None else BUNDLED_TRANSLATOR,
        "sha256": info.sha256,
        "config": info.config,
    }
    manifest = {
        "version": MANIFEST_VERSION,
        "tool": f"sketchify {__version__}",
        "config": {
            "pipeline": config.pipeline.to_dict(),
            "seed": config.seed,
            "episodes_per_shard": config.shard_size,
            "precision": info.precision,
            "batch_size": config.batch_size,
            "threads": config.threads,
            "translator": translator_entry,
        },
        "seed": config.seed,
        "translator": translator_entry,
        "inputs": inputs,
        "planned_shards": 0,
        "complete": False,
        "shards": [],
    }
    pipeline = config.pipeline
    if pipeline.cameras:  # several cameras; a one-camera manifest stays as it was
        manifest["cameras"] = [{"name": camera_name(t), "topic": t} for t in pipeline.cameras]
        manifest["goal_camera"] = camera_name(pipeline.goal_topic or "")
    return manifest


def _progress(config: RelabelConfig, shards: list[ShardPlan], kept: Mapping[str, Any]) -> Any:
    if not config.progress:
        return None
    from sketchify.progress import bar

    done = sum(s.episodes for s in shards if s.name in kept)
    return bar(sum(s.episodes for s in shards), f"relabel ({config.engine})", "ep", initial=done)
