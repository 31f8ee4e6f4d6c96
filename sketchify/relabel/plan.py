"""The plan: which recordings go into which shard, and in which work unit.

The plan is a function of the inputs (their paths and indexes) and the config only, never of the
engine, the worker count or which shards exist already, so any engine and any number of
workers give the same bytes (docs/design.md, "Relabel").

* **Keys.** A recording's key prefix is its path relative to the input argument it was found
  under (``IN/left/run.mcap`` -> ``left_run``; a recording given directly: its stem), so adding
  an unrelated recording never changes another one's keys, and so never A's draws for them.
  Two recordings that would give the same prefix are refused before any work.
* **Counts from indexes.** Planning reads no message payload: one episode per recording with
  ``episodes.split = "file"``; a LeRobot dataset's count is in its metadata; a recording split
  by gap or marker is estimated from its index (``index_episode_count``). A count is only used to
  cut shards and work units; the episodes themselves are what the workers read.
* **Shards and parts.** Recordings are packed in sorted order into shards of about
  ``episodes_per_shard`` planned episodes (a recording with more gets a shard of its own; a
  LeRobot dataset larger than a shard is cut into shard-sized slices). Each shard is cut again
  into *parts* of about ``batch_size`` planned episodes: a part is the unit of work an engine
  schedules (a tar fragment), so two workers stay balanced whatever the shard count.
"""

from __future__ import annotations

import dataclasses
import logging
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from sketchify.episodes.model import safe_id
from sketchify.pipeline import Pipeline
from sketchify.relabel.errors import RelabelError
from sketchify.shards import shard_name

log = logging.getLogger("sketchify")


@dataclass(frozen=True)
class RecordingPlan:
    path: str
    natural: str  # the id prefix the reader gives: safe_id(stem)
    prefix: str  # the key prefix used in the shards
    # A slice [start, stop) of a LeRobot dataset's episodes (their order in its metadata): a
    # dataset larger than a shard is cut into several plan entries, so shards keep their size
    # and workers share the dataset. None: the whole recording.
    episodes: tuple[int, int] | None = None

    @property
    def label(self) -> str:
        """How the manifest lists it: the path, with the slice of a cut dataset."""
        return self.path if self.episodes is None else f"{self.path}[{self.episodes[0]}:{self.episodes[1]}]"


@dataclass(frozen=True)
class PartPlan:
    """One unit of work: consecutive recordings of one shard, written as one tar fragment."""

    shard: int
    index: int  # within the shard
    recordings: tuple[RecordingPlan, ...]
    episodes: int  # planned


@dataclass(frozen=True)
class ShardPlan:
    index: int
    recordings: tuple[RecordingPlan, ...]
    episodes: int  # planned (from indexes); failures make the real number smaller
    parts: tuple[PartPlan, ...] = ()

    @property
    def name(self) -> str:
        return shard_name(self.index)

    @property
    def labels(self) -> list[str]:
        return [r.label for r in self.recordings]


def natural_id(path: str | Path) -> str:
    """The episode id prefix a reader gives a recording: safe_id of the file stem."""
    p = Path(path)
    return safe_id(p.name if p.is_dir() else p.stem)


def key_prefix(path: Path, root: Path | None) -> str:
    """``path`` relative to the input directory ``root`` it was found under, suffix dropped, as
    a key (``left/run.mcap`` -> ``left_run``); its stem when given directly (``root`` None)."""
    if root is None:
        return natural_id(path)
    rel = path.relative_to(root)
    name = rel.as_posix() if path.is_dir() else rel.with_suffix("").as_posix()
    return safe_id(name)


def find_inputs(inputs: Sequence[str], pipeline: Pipeline | None = None) -> list[RecordingPlan]:
    """The recordings under ``inputs``, sorted by path, each with its key prefix."""
    from sketchify.episodes import find_recordings

    prefixes: dict[str, str] = {}
    for raw in inputs:
        found = find_recordings([Path(raw)])
        root = Path(raw)
        direct = (len(found) == 1 and found[0] in (root, root.parent)) or root.is_file()
        for path in found:
            prefixes.setdefault(str(path), key_prefix(path, None if direct else root))
    recordings = [
        RecordingPlan(path=p, natural=natural_id(p), prefix=prefixes[p]) for p in sorted(prefixes)
    ]
    split = pipeline is not None and pipeline.episodes.split != "file"
    _refuse_clashes(recordings, split)
    return recordings


_EPISODE_SUFFIX = re.compile(r"^(.*)_\d+$")


def _refuse_clashes(recordings: Sequence[RecordingPlan], split: bool) -> None:
    """Two recordings whose keys could coincide stop the job (renaming one would change keys,
    and A's draws, of a recording that was there before): the same prefix twice, or, where a
    recording gives several episodes (``prefix_000``...: split, or a LeRobot dataset), a prefix
    that looks like one of them."""
    from sketchify.episodes.lerobot import is_lerobot_root

    first: dict[str, str] = {}
    for rec in recordings:
        other = first.setdefault(rec.prefix, rec.path)
        if other != rec.path:
            _clash(rec.path, other, rec.prefix, same=True)
    for rec in recordings:
        m = _EPISODE_SUFFIX.match(rec.prefix)
        while m:
            other = first.get(m.group(1))
            if other is not None and (split or is_lerobot_root(Path(other))):
                _clash(rec.path, other, rec.prefix)
            m = _EPISODE_SUFFIX.match(m.group(1))


def _clash(path: str, other: str, key: str, same: bool = False) -> None:
    whose = f"are {other}'s too" if same else f"could be those of {other}'s episodes"
    raise RelabelError(
        f"{path}: its sample keys ({key!r}) {whose}; rename one, or give their parent "
        "directories as inputs so the keys include the sub-directory"
    )


def episode_key(recording: RecordingPlan, episode_id: str) -> str:
    """The sample key of a reader's episode: its id with the recording's prefix in front."""
    if recording.prefix == recording.natural:
        return episode_id
    if episode_id.startswith(recording.natural):
        return recording.prefix + episode_id[len(recording.natural) :]
    return f"{recording.prefix}-{episode_id}"


def plan_shards(
    recordings: Sequence[RecordingPlan], counts: Sequence[int], per_shard: int, per_part: int = 0
) -> list[ShardPlan]:
    """Pack recordings, in order, into shards of at most ``per_shard`` planned episodes, each
    cut into parts of at most ``per_part`` (0: one part per shard)."""
    groups = _pack(list(zip(recordings, counts, strict=True)), per_shard)
    shards = []
    for index, group in enumerate(groups):
        parts = _pack(group, per_part) if per_part else [group]
        shards.append(
            ShardPlan(
                index=index,
                recordings=tuple(r for r, _ in group),
                episodes=sum(n for _, n in group),
                parts=tuple(
                    PartPlan(index, k, tuple(r for r, _ in p), sum(n for _, n in p))
                    for k, p in enumerate(parts)
                ),
            )
        )
    return shards


def _pack(
    items: list[tuple[RecordingPlan, int]], limit: int
) -> list[list[tuple[RecordingPlan, int]]]:
    groups: list[list[tuple[RecordingPlan, int]]] = []
    group: list[tuple[RecordingPlan, int]] = []
    total = 0
    for rec, n in items:
        if group and total + n > limit:
            groups.append(group)
            group, total = [], 0
        group.append((rec, n))
        total += n
    if group:
        groups.append(group)
    return groups


def cut_datasets(
    recordings: Sequence[RecordingPlan], counts: Sequence[int], per_shard: int
) -> tuple[list[RecordingPlan], list[int]]:
    """LeRobot datasets with more episodes than a shard holds, cut into shard-sized slices."""
    out: list[RecordingPlan] = []
    sizes: list[int] = []
    for rec, n in zip(recordings, counts, strict=True):
        # only a dataset can count more than one episode without a split (its info.json was
        # read once, for the count; this only looks for it)
        if n <= per_shard or not (Path(rec.path) / "meta" / "info.json").is_file():
            out.append(rec)
            sizes.append(n)
            continue
        for start in range(0, n, per_shard):
            stop = min(start + per_shard, n)
            out.append(dataclasses.replace(rec, episodes=(start, stop)))
            sizes.append(stop - start)
    return out, sizes


def count_episodes(path: str, pipeline: Pipeline) -> int:
    """Planned episodes of one recording, from its index or metadata only (0 if it cannot be
    opened: the worker that reads it reports why)."""
    from sketchify.episodes.reader import index_episode_count
    from sketchify.errors import SketchifyError

    try:
        return index_episode_count(Path(path), pipeline)
    except SketchifyError:
        return 0
    except Exception as err:  # a library error the reader did not wrap: the worker says it again
        log.debug("%s: cannot plan from its index: %s", path, err)
        return 0


def make_plan(
    recordings: Sequence[RecordingPlan], pipeline: Pipeline, per_shard: int, per_part: int
) -> list[ShardPlan]:
    """The shards of ``recordings`` (``find_inputs``), from their indexes only."""
    counts = [count_episodes(r.path, pipeline) for r in recordings]
    cut, sizes = cut_datasets(recordings, counts, per_shard)
    return plan_shards(cut, sizes, per_shard, per_part)


def known_parts(
    recordings: Sequence[RecordingPlan], pipeline: Pipeline, per_shard: int, per_part: int
) -> int | None:
    """The plan's part count where it is known without opening a recording (one episode per
    file, no LeRobot dataset), else None: more workers than parts would only idle."""
    if pipeline.episodes.split != "file":
        return None
    if any((Path(r.path) / "meta" / "info.json").is_file() for r in recordings):
        return None
    shards = plan_shards(recordings, [1] * len(recordings), per_shard, per_part)
    return sum(len(s.parts) for s in shards)
