"""``OUT/manifest.json``: what made the shards and what each holds (schema manifest.schema.json).

The manifest is rewritten atomically each time a shard is finished, so after a crash it lists
exactly the shards that are complete; ``--resume`` trusts a shard only if its sha256 matches.
It holds no host names and no times but the inputs' mtimes: the same run on the same input
files gives the same manifest bytes.

Each input is listed with its size, mtime and a content fingerprint (``input_entry``), so
``--resume`` can tell which recordings changed since and redo only their shards.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from sketchify.atomic import atomic_write_bytes
from sketchify.shards.errors import ShardError

MANIFEST_NAME = "manifest.json"
FAILURES_NAME = "failures.jsonl"
MANIFEST_VERSION = 1
# The content fingerprint reads this much from the start and from the end of each file: where
# bag and MCAP writers put headers, indexes and CRCs, so a rewrite shows up without reading
# gigabytes. A change in the middle alone that keeps size and mtime goes unseen.
FINGERPRINT_BYTES = 64 * 1024
# The manifest's translator path when relabel used the bundled default (a path would differ per install).
BUNDLED_TRANSLATOR = "<bundled default>"
SCHEMA_DIR = Path(__file__).resolve().parent.parent / "schemas"


def shard_name(index: int) -> str:
    return f"shard-{index:06d}.tar"


def input_entry(path: str | Path) -> dict[str, Any]:
    """A recording as the manifest lists it: path, bytes, mtime_ns and fingerprint (sha256 over
    each file's relative name, size and first and last FINGERPRINT_BYTES; a directory recording,
    a ROS 2 bag or a LeRobot dataset, over all its files in sorted order)."""
    path = Path(path)
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    digest = hashlib.sha256()
    size = mtime = 0
    for f in files:
        st = f.stat()
        size += st.st_size
        mtime = max(mtime, st.st_mtime_ns)
        name = f.relative_to(path).as_posix() if path.is_dir() else ""
        digest.update(f"{name}\0{st.st_size}\0".encode())
        digest.update(_ends(f, st.st_size))
    return {"path": str(path), "bytes": size, "mtime_ns": mtime, "fingerprint": digest.hexdigest()}


def _ends(path: Path, size: int) -> bytes:
    with open(path, "rb") as f:
        if size <= 2 * FINGERPRINT_BYTES:
            return f.read()
        head = f.read(FINGERPRINT_BYTES)
        f.seek(size - FINGERPRINT_BYTES, os.SEEK_SET)
        return head + f.read(FINGERPRINT_BYTES)


def _validator(name: str):
    import jsonschema

    schema = json.loads((SCHEMA_DIR / name).read_text())
    return jsonschema.Draft202012Validator(schema)


def validate_manifest(manifest: dict[str, Any], where: str | Path) -> None:
    errors = sorted(
        _validator("manifest.schema.json").iter_errors(manifest),
        key=lambda e: list(e.absolute_path),
    )
    if errors:
        err = errors[0]
        at = ".".join(str(p) for p in err.absolute_path) or "top level"
        raise ShardError(f"{where}: invalid manifest: {at}: {err.message}")


def encode_manifest(manifest: dict[str, Any]) -> bytes:
    # Indented for people; sorted keys so the bytes are reproducible.
    return (
        json.dumps(manifest, indent=1, sort_keys=True, ensure_ascii=False, allow_nan=False) + "\n"
    ).encode()


def write_manifest(out: str | Path, manifest: dict[str, Any]) -> None:
    path = Path(out) / MANIFEST_NAME
    validate_manifest(manifest, path)
    try:
        atomic_write_bytes(path, encode_manifest(manifest))
    except OSError as err:
        raise ShardError(f"{path}: cannot write manifest: {err}") from err


def read_manifest(out: str | Path) -> dict[str, Any]:
    """The manifest of the shard directory ``out`` (validated against its schema)."""
    out = Path(out)
    path = out / MANIFEST_NAME if out.is_dir() or not out.name.endswith(".json") else out
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ShardError(f"{path}: no manifest (not a sketchify relabel output?)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ShardError(f"{path}: unreadable manifest: {err}") from err
    validate_manifest(manifest, path)
    return manifest


def encode_failures(failures: list[dict[str, Any]]) -> bytes:
    lines = [
        json.dumps(f, sort_keys=True, ensure_ascii=False, allow_nan=False) + "\n" for f in failures
    ]
    return "".join(lines).encode()


def write_failures(out: str | Path, failures: list[dict[str, Any]]) -> None:
    path = Path(out) / FAILURES_NAME
    try:
        atomic_write_bytes(path, encode_failures(failures))
    except OSError as err:
        raise ShardError(f"{path}: cannot write failures: {err}") from err
