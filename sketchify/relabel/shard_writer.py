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
sketch, state, timestamps); the frames stream from the episode one at a time.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import re
import secrets
import tarfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from sketchify.atomic import TMP_SUFFIX, fsync_dir, tmp_path
from sketchify.relabel.errors import RelabelError
from sketchify.relabel.samples import Failure, SampleHead, obs_members
from sketchify.shards import ShardError
from sketchify.shards.writer import encode_json, encode_npy, frame_digits

BLOCK = tarfile.BLOCKSIZE  # 512
RECORD = tarfile.RECORDSIZE  # 10240
_PART = re.compile(r"^(shard-\d{6}\.tar)\.part(\d{4})(\.[0-9a-f]{12})?$")
_MODE, _MTIME = 0o644, 0


def part_name(shard: str, index: int) -> str:
    return f"{shard}.part{index:04d}{TMP_SUFFIX}"


def attempt_name(shard: str, index: int) -> str:
    """The file one attempt at a part writes before renaming it to ``part_name``: a name no
    other attempt, on any node, writes (random, not the pid: two nodes can share a pid)."""
    return f"{shard}.part{index:04d}.{secrets.token_hex(6)}{TMP_SUFFIX}"


def is_part(name: str) -> bool:
    return bool(_PART.match(name.removesuffix(TMP_SUFFIX))) and name.endswith(TMP_SUFFIX)


def member_header(name: str, size: int) -> bytes:
    """The tar header ``tarfile`` writes for a regular member (PAX format, mtime 0, mode 0644,
    uid/gid 0, no owner names): a plain ustar block for short ASCII names, built here directly
    because tarfile's generic path is most of the writing time; anything else goes to tarfile."""
    raw = name.encode("ascii", "strict") if name.isascii() else b""
    if not raw or len(raw) > 100 or size >= 8**11:
        info = tarfile.TarInfo(name)
        info.size, info.mtime, info.mode = size, _MTIME, _MODE
        info.uid = info.gid = 0
        info.uname = info.gname = ""
        info.type = tarfile.REGTYPE
        return info.tobuf(tarfile.PAX_FORMAT, "utf-8", "surrogateescape")
    head = b"".join((
        raw.ljust(100, b"\0"),
        b"%07o\0" % _MODE, b"%07o\0" % 0, b"%07o\0" % 0,
        b"%011o\0" % size, b"%011o\0" % _MTIME,
        b"        ",  # checksum, counted as spaces
        tarfile.REGTYPE, b"\0" * 100, tarfile.POSIX_MAGIC,
        b"\0" * 32, b"\0" * 32, b"\0" * 8, b"\0" * 8, b"\0" * 155,  # owner, group, dev: none
    )).ljust(BLOCK, b"\0")  # fmt: skip
    chksum = b"%06o\0" % sum(head)
    return head[:148] + chksum + head[155:]


def _member(name: str, data: bytes) -> bytes:
    pad = -len(data) % BLOCK
    return member_header(name, len(data)) + data + b"\0" * pad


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
        digits = frame_digits(len(ep))
        before = [
            (f"{k}.actions.npy", encode_npy(ep.actions.astype("float32", copy=False))),
            (f"{k}.goal.jpg", head.goal_jpg),
            (f"{k}.meta.json", encode_json(head.meta)),
        ]
        after = [(f"{k}.sketch.png", head.sketch_png)]
        if ep.state is not None:
            after.append((f"{k}.state.npy", encode_npy(ep.state.astype("float32", copy=False))))
        after.append((f"{k}.timestamps.npy", encode_npy(ep.stamps_ns.astype("int64", copy=False))))
        try:
            for name, data in before:
                self._file.write(_member(name, data))
            for i, (ext, data) in enumerate(obs_members(head)):
                self._file.write(_member(f"{k}.obs.{i:0{digits}d}.{ext}", data))
            for name, data in after:
                self._file.write(_member(name, data))
        except OSError as err:
            raise ShardError(f"{self.shard}: cannot write shard: {err}") from err
        self.keys.append(k)
        self.steps += len(ep)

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
            tail = b"\0" * (2 * BLOCK)
            tail += b"\0" * (-(size + len(tail)) % RECORD)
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
    return {
        "name": name,
        "sha256": digest.hexdigest(),
        "bytes": size,
        "episodes": len(keys),
        "steps": sum(p.steps for p in parts),
        "keys": keys,
        "recordings": list(labels),
        "failures": [f.to_dict() for p in parts for f in p.failures],
    }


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
