"""WebDataset-compatible tar shards: writer, reader, manifest (docs/design.md, "Shards")."""

from sketchify.shards.errors import ShardError
from sketchify.shards.manifest import (
    FAILURES_NAME,
    MANIFEST_NAME,
    read_manifest,
    shard_name,
    write_failures,
    write_manifest,
)
from sketchify.shards.reader import open_shards, read_shard, shard_paths
from sketchify.shards.sample import ShardSample, check_key
from sketchify.shards.writer import ShardInfo, ShardWriter, encode_npy, sha256_file, write_shard

__all__ = [
    "FAILURES_NAME",
    "MANIFEST_NAME",
    "ShardError",
    "ShardInfo",
    "ShardSample",
    "ShardWriter",
    "check_key",
    "encode_npy",
    "open_shards",
    "read_manifest",
    "read_shard",
    "sha256_file",
    "shard_name",
    "shard_paths",
    "write_failures",
    "write_manifest",
    "write_shard",
]
