"""Joining a shard's parts: in part order, hashed as written, the parts removed after."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from sketchify.relabel.errors import RelabelError
from sketchify.relabel.shard_writer import PartResult, assemble_shard, part_name
from sketchify.shards.tar import BLOCK


def _parts(out: Path, sizes: list[int]) -> list[PartResult]:
    """Parts of whole tar blocks, of random bytes (an empty one too), written where the job's
    workers leave them."""
    rng = np.random.default_rng(0)
    results = []
    for k, blocks in enumerate(sizes):
        (out / part_name("shard-000000.tar", k)).write_bytes(rng.bytes(blocks * BLOCK))
        results.append(PartResult(shard=0, index=k, keys=(f"ep{k}",), steps=1, failures=(), pid=0, host="h"))
    return results


def _join(out: Path, sizes: list[int]) -> bytes:
    entry = assemble_shard(out, "shard-000000.tar", ["r"], _parts(out, sizes))
    data = (out / "shard-000000.tar").read_bytes()
    assert entry["sha256"] == hashlib.sha256(data).hexdigest() and entry["bytes"] == len(data)
    assert not list(out.glob("*.part*"))  # the parts are removed once the shard is in place
    return data


def test_parts_join_in_order_with_the_archive_end(tmp_path):
    data = _join(tmp_path, [3, 0, 2048 + 5])
    rng = np.random.default_rng(0)
    assert data[: (3 + 2053) * BLOCK] == rng.bytes(3 * BLOCK) + rng.bytes(0) + rng.bytes(2053 * BLOCK)
    assert data[(3 + 2053) * BLOCK :] == bytes(len(data) - (3 + 2053) * BLOCK)  # zero blocks end it


def test_a_part_that_is_not_whole_blocks_is_refused(tmp_path):
    (tmp_path / part_name("shard-000000.tar", 0)).write_bytes(b"x" * (BLOCK + 1))
    part = PartResult(shard=0, index=0, keys=("ep0",), steps=1, failures=(), pid=0, host="h")
    with pytest.raises(RelabelError, match="not whole tar blocks"):
        assemble_shard(tmp_path, "shard-000000.tar", ["r"], [part])
