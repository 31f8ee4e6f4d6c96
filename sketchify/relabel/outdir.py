"""OUT: refuse foreign files, resume, overwrite.

``manifest.json`` is the journal: written before the first shard and rewritten atomically after
each shard is in place, with the shard's sha256, size and the failures met while making it.
``--resume`` keeps a shard only if the manifest lists it with the same plan entry, its sha256
matches and none of its recordings changed since (size, mtime or fingerprint: the shards of a
changed recording are redone, and the log says which); everything else (missing shards,
damaged ones, a shard renamed into place just before a ``kill -9`` but not yet listed, part and
``*.tmp`` leftovers) is removed and redone. Since each shard is deterministic, the resumed output
is byte-identical to an uninterrupted run.
"""

from __future__ import annotations

import contextlib
import json
import logging
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from sketchify.atomic import TMP_SUFFIX, atomic_write_bytes, fsync_dir
from sketchify.errors import SketchifyError
from sketchify.relabel.config import RelabelConfig
from sketchify.relabel.errors import RelabelError
from sketchify.relabel.plan import ShardPlan
from sketchify.relabel.shard_writer import is_part
from sketchify.shards import ShardError
from sketchify.shards.manifest import FAILURES_NAME, MANIFEST_NAME, read_manifest
from sketchify.shards.writer import sha256_file

log = logging.getLogger("sketchify")

SHARD_FILE = re.compile(r"^shard-\d{6}\.tar$")


def is_ours(name: str) -> bool:
    base = name.removesuffix(TMP_SUFFIX)
    return base in (MANIFEST_NAME, FAILURES_NAME) or bool(SHARD_FILE.match(base)) or is_part(name)


def refuse_foreign(out: Path, config: RelabelConfig) -> None:
    if out.exists() and not out.is_dir():
        raise RelabelError(f"{out}: exists and is not a directory")
    if not out.exists() or config.overwrite:
        return
    foreign = sorted(p.name for p in out.iterdir() if not is_ours(p.name))
    if foreign:
        raise RelabelError(
            f"{out}: holds files that are not relabel output ({foreign[0]}"
            f"{', ...' if len(foreign) > 1 else ''}); choose an empty OUT or pass --overwrite"
        )


def prepare_out(out: Path, config: RelabelConfig, manifest: Mapping[str, Any]) -> dict[str, Any] | None:
    """Check OUT; return the old manifest to resume from (None: start afresh)."""
    refuse_foreign(out, config)
    out.mkdir(parents=True, exist_ok=True)
    if not [p.name for p in out.iterdir() if is_ours(p.name)]:
        return None
    if config.overwrite:
        remove_unlisted(out, keep=set())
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
    checks = (
        ("config", old.get("config"), manifest["config"]),
        ("inputs", _paths(old.get("inputs")), _paths(manifest["inputs"])),
    )
    for key, was, now in checks:
        if was != now:
            raise RelabelError(
                f"{out / MANIFEST_NAME}: made with different {key} ({first_difference(was, now)}); "
                "pass --overwrite to start again"
            )
    return old


def _paths(inputs: Any) -> list[Any]:
    return [i.get("path") if isinstance(i, Mapping) else i for i in inputs or []]


def first_difference(a: Any, b: Any, where: str = "") -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if a.get(k) != b.get(k):
                return first_difference(a.get(k), b.get(k), f"{where}.{k}" if where else k)
    return f"{where or 'value'}: {a!r} -> {b!r}"


def changed_recordings(old: Mapping[str, Any], inputs: Sequence[Mapping[str, Any]]) -> dict[str, str]:
    """Recordings whose size, mtime or fingerprint differ from the old manifest's: path -> what."""
    before = {i["path"]: i for i in old.get("inputs", [])}
    changed = {}
    for now in inputs:
        was = before.get(now["path"])
        if was is None:
            continue
        what = [k for k in ("bytes", "mtime_ns", "fingerprint") if was.get(k) != now[k]]
        if what:
            changed[now["path"]] = ", ".join(what)
    return changed


def kept_entries(
    out: Path,
    old: Mapping[str, Any] | None,
    shards: Sequence[ShardPlan],
    changed: Mapping[str, str],
) -> dict[str, dict[str, Any]]:
    """Manifest entries of shards that exist with the listed sha256, the same plan and no
    recording changed since."""
    if old is None:
        return {}
    planned = {s.name: s for s in shards}
    kept = {}
    for entry in old["shards"]:
        name = entry["name"]
        path = out / name
        shard = planned.get(name)
        if shard is None or shard.labels != entry["recordings"] or not path.is_file():
            continue
        moved = [r.path for r in shard.recordings if r.path in changed]
        if moved:
            log.warning(
                "%s: redoing it, %s changed since (%s)",
                path, moved[0] if len(moved) == 1 else f"{len(moved)} recordings", changed[moved[0]],
            )  # fmt: skip
            continue
        if path.stat().st_size == entry["bytes"] and sha256_file(path) == entry["sha256"]:
            kept[name] = entry
        else:
            log.warning("%s: damaged (sha256 differs from the manifest); redoing it", path)
    return kept


def remove_unlisted(out: Path, keep: set[str]) -> None:
    """Remove temp and part files, and shard files not in ``keep`` (they are redone)."""
    removed = False
    for p in sorted(out.iterdir()):
        if (p.name.endswith(TMP_SUFFIX) and is_ours(p.name)) or (
            SHARD_FILE.match(p.name) and p.name not in keep
        ):
            p.unlink()
            removed = True
    if removed:
        fsync_dir(out)


def remove_temps(out: Path) -> None:
    with contextlib.suppress(OSError):
        for p in out.iterdir():
            if p.name.endswith(TMP_SUFFIX) and is_ours(p.name):
                with contextlib.suppress(OSError):
                    p.unlink()


_SHARDS = "\0shards\0"  # stands for the shard list while the rest is encoded (JSON: "\u0000...")


class ManifestJournal:
    """Rewrites ``manifest.json`` after each shard with exactly ``encode_manifest``'s bytes, but
    encodes each shard's entry once. Validating and re-encoding the whole manifest per shard
    (``write_manifest``) is quadratic in the shard count, and was most of the main process's
    CPU in a two-worker run, on the cores the workers need. The job validates the complete
    manifest (``write_manifest``); what it journals before is built by the same code."""

    def __init__(self, out: Path) -> None:
        self.path = out / MANIFEST_NAME
        self._encoded: dict[str, tuple[Mapping[str, Any], str]] = {}
        self._head: tuple[dict[str, Any], str, str] | None = None

    def write(self, manifest: Mapping[str, Any]) -> None:
        try:
            atomic_write_bytes(self.path, self.encode(manifest))
        except OSError as err:
            raise ShardError(f"{self.path}: cannot write manifest: {err}") from err

    def encode(self, manifest: Mapping[str, Any]) -> bytes:
        """``encode_manifest(manifest)``: with ``indent=1`` the list under the top-level key
        "shards" holds its items at depth 2, each encoded as alone with every line indented by
        two more spaces (JSON strings hold no raw newline)."""
        head, tail = self._around(manifest)
        items = [self._entry(e) for e in manifest["shards"]]
        body = "[\n  " + ",\n  ".join(items) + "\n ]" if items else "[]"
        return (head + body + tail + "\n").encode()

    def _around(self, manifest: Mapping[str, Any]) -> tuple[str, str]:
        """The text before and after the shard list, encoded again only when a top-level value
        is another object (the job replaces values, never changes them in place)."""
        rest = {k: v for k, v in manifest.items() if k != "shards"}
        cached = self._head
        if cached is None or cached[0].keys() != rest.keys() or any(cached[0][k] is not v for k, v in rest.items()):
            head, sep, tail = _dumps({**rest, "shards": _SHARDS}).partition(_dumps(_SHARDS))
            assert sep, "the placeholder is in the encoded manifest"
            cached = self._head = (rest, head, tail)
        return cached[1], cached[2]

    def _entry(self, entry: Mapping[str, Any]) -> str:
        cached = self._encoded.get(entry["name"])
        if cached is None or cached[0] is not entry:  # entries are never changed once made
            cached = (entry, _dumps(entry).replace("\n", "\n  "))
            self._encoded[entry["name"]] = cached
        return cached[1]


def _dumps(value: Any) -> str:
    # encode_manifest's settings
    return json.dumps(value, indent=1, sort_keys=True, ensure_ascii=False, allow_nan=False)
