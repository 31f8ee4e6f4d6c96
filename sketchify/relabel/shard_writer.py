"""Shard writing: work units write tar *fragments*; a shard is its fragments joined.

A tar archive is its members one after another, then two zero blocks and zero padding to a
multiple of the record size (10240 bytes). So each part of a shard (``plan.PartPlan``) is
written as members only, under ``<shard>.part<k>.tmp`` in OUT, and the shard is assembled by
copying its parts in order into ``<shard>.tmp``, ending the archive, fsync and rename.

A part is safe to run twice (a Ray task retried after its node was lost, while the first
attempt may still be writing): each attempt writes its own file,
``<shard>.part<k>.<attempt>.tmp`` (``attempt``: 12 random hex digits), and publishes it with
one rename onto ``<shard>.part<k>.tmp`` once it is complete. A rename is atomic, so the part's
name holds nothing or one attempt's whole bytes, never two attempts' interleaved, and never a
part cut short; a later attempt replaces it with the same bytes (a part is a pure function of
its plan entry). The driver joins a part only once a task has returned it, after its rename.
An attempt killed mid-write leaves only its own file, which the job removes when it ends. The bytes
are exactly those ``sketchify.shards.ShardWriter`` writes for the same samples (tested), and do
not depend on which worker, process or machine wrote which part.

Within a sample, members are written in sorted name order (actions, goal, meta, the frames,
sketch, state, timestamps: ``shards.writer.ordered_members``, whose tar bytes come from
``shards.tar``); the frames stream from the episode one at a time, camera by camera when it has
several.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import re
import secrets
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sketchify.atomic import TMP_SUFFIX, fsync_dir, tmp_path
from sketchify.relabel.errors import RelabelError
from sketchify.relabel.samples import Failure, SampleHead, obs_members
from sketchify.shards import ShardError
from sketchify.shards.tar import BLOCK, archive_end, member
from sketchify.shards.tar import member_header as member_header  # where it was first
from sketchify.shards.writer import ordered_members

_PART = re.compile(r"^(shard-\d{6}\.tar)\.part(\d{4})(\.[0-9a-f]{12})?$")
# The tar bytes come from sketchify.shards.tar (re-exported here: the part writer's member is
# looked up at call time, so a test can make the disk fill up under it).
_member = member


def part_name(shard: str, index: int) -> str:
    return f"{shard}.part{index:04d}{TMP_SUFFIX}"


def attempt_name(shard: str, index: int) -> str:
    """The file one attempt at a part writes before renaming it to ``part_name``: a name no
    other attempt, on any node, writes (random, not the pid: two nodes can share a pid)."""
    return f"{shard}.part{index:04d}.{secrets.token_hex(6)}{TMP_SUFFIX}"


def is_part(name: str) -> bool:
    return bool(_PART.match(name.removesuffix(TMP_SUFFIX))) and name.endswith(TMP_SUFFIX)


@dataclass
class PartWriter:
    """Writes one part (members only) to ``path``: ``with PartWriter(p) as w: w.write(head)``.
    It writes an attempt file of its own and renames it to ``path`` on leaving, so ``path``
    appears complete or not at all (the module docstring). A failure removes the attempt file
    and raises ShardError naming the shard."""

    path: Path
    shard: Path
    keys: list[str] = field(default_factory=list)
    steps: int = 0
    dropped_no_frame: int = 0  # trailing rows of a short video, left out of its sample
    _file: io.BufferedWriter | None = None
    _attempt: Path | None = None

    def __enter__(self) -> PartWriter:
        match = _PART.match(self.path.name.removesuffix(TMP_SUFFIX))
        assert match is not None and match.group(3) is None, f"not a part name: {self.path.name}"
        self._attempt = self.path.with_name(attempt_name(match.group(1), int(match.group(2))))
        try:
            self._file = open(self._attempt, "wb")
        except OSError as err:
            raise ShardError(f"{self.shard}: cannot write shard: {err}") from err
        return self

    def write(self, head: SampleHead) -> None:
        assert self._file is not None, "PartWriter used outside 'with'"
        k, ep = head.key, head.episode
        frames: dict[str | None, Any] = (
            {c: obs_members(head, c) for c in ep.views} if ep.views else {None: obs_members(head)}
        )
        members = ordered_members(
            k, head.meta, head.goal_jpg, head.sketch_png, ep.actions, ep.stamps_ns, ep.state, frames, len(ep)
        )
        try:
            for name, data in members:
                self._file.write(_member(name, data))
        except OSError as err:
            raise ShardError(f"{self.shard}: cannot write shard: {err}") from err
        self.keys.append(k)
        self.steps += len(ep)
        self.dropped_no_frame += int(ep.meta.get("dropped_no_frame") or 0)

    def __exit__(self, exc_type, exc, tb) -> None:
        f, self._file = self._file, None
        error: OSError | None = None
        if f is not None:
            try:
                f.close()
            except OSError as err:
                error = err
        attempt = self._attempt
        if attempt is None:
            return
        if exc_type is None and error is None:
            try:
                os.replace(attempt, self.path)  # published whole: the module docstring
                return
            except OSError as err:
                error = err
        with contextlib.suppress(OSError):
            attempt.unlink()
        if exc_type is None and error is not None:
            raise ShardError(f"{self.shard}: cannot write shard: {error}") from error


@dataclass(frozen=True)
class PartResult:
    """What a worker sends back for one part (small: no sample bytes)."""

    shard: int
    index: int
    keys: tuple[str, ...]
    steps: int
    failures: tuple[Failure, ...]
    pid: int  # the process that wrote it
    host: str
    peak_rss_kb: int = 0  # that process's peak resident memory so far
    dropped_no_frame: int = 0


def assemble_shard(
    out: Path, name: str, labels: Sequence[str], parts: Sequence[PartResult]
) -> dict[str, object]:
    """Join the parts of shard ``name`` (in part order) into the shard, atomically; return its
    manifest entry. The part files are removed once the shard is in place."""
    path = out / name
    tmp = tmp_path(path)
    digest, size = hashlib.sha256(), 0
    files = [out / part_name(name, p.index) for p in parts]
    try:
        with open(tmp, "wb") as f:
            for src in files:
                size += _copy(src, f, digest)
            tail = archive_end(size)
            f.write(tail)
            digest.update(tail)
            size += len(tail)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as err:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise ShardError(f"{path}: cannot write shard: {err}") from err
    fsync_dir(out)
    for src in files:
        with contextlib.suppress(OSError):
            src.unlink()
    keys = [k for p in parts for k in p.keys]
    dropped = sum(p.dropped_no_frame for p in parts)
    entry: dict[str, object] = {
        "name": name,
        "sha256": digest.hexdigest(),
        "bytes": size,
        "episodes": len(keys),
        "steps": sum(p.steps for p in parts),
        "keys": keys,
        "recordings": list(labels),
        "failures": [f.to_dict() for p in parts for f in p.failures],
    }
    if dropped:  # listed only where rows went: shards of recordings without them keep their manifest bytes
        entry["dropped_no_frame"] = dropped
    return entry


def _copy(src: Path, dst: io.BufferedWriter, digest: hashlib._Hash) -> int:
    n = 0
    try:
        with open(src, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                dst.write(block)
                digest.update(block)
                n += len(block)
    except FileNotFoundError:
        raise RelabelError(f"{src}: a finished part is missing (removed while running?)") from None
    if n % BLOCK:
        raise RelabelError(f"{src}: part of {n} bytes is not whole tar blocks")
    return n
