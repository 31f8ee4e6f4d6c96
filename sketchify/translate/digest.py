"""A file's sha256, torch-free: ``sketchify translate`` hashes the checkpoint on its I/O thread
while torch imports (~50 ms off the start for a 45 MB PhotoSketch file), and the load that
follows takes that digest instead of hashing again."""

from __future__ import annotations

import hashlib
import os
import threading
from pathlib import Path

_lock = threading.Lock()
_ahead: dict[tuple[str, int, int], str] = {}


def file_sha256(path: str | Path) -> str:
    """The digest of the file's bytes now: one ``hash_ahead`` made of the same file (path, size
    and mtime) is used once, so a long-lived process never keeps a stale one."""
    with _lock:
        made = _ahead.pop(_key(path), None)
    return made or _digest(path)


def hash_ahead(path: str | Path) -> None:
    """Hash ``path`` for the next ``file_sha256`` of it (errors are left to that call)."""
    try:
        key, digest = _key(path), _digest(path)
    except OSError:
        return
    with _lock:
        _ahead[key] = digest


def _key(path: str | Path) -> tuple[str, int, int]:
    st = os.stat(path)
    return os.path.realpath(path), st.st_size, st.st_mtime_ns


def _digest(path: str | Path) -> str:
    digest = hashlib.sha256()  # releases the GIL on each 1 MB chunk
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()
