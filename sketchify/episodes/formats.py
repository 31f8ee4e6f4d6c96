"""Which files are recordings, and what format each is, decided by content rather than by name.

Formats: ``"ros1"`` (a ROS 1 bag), ``"ros2-sqlite3"`` / ``"ros2-mcap"`` (a ROS 2 bag directory with
``metadata.yaml``, or a lone ``.db3`` file), ``"mcap"`` (a single MCAP file of any profile, ROS 2
ones written by rosbag2 included: they are read through the ``mcap`` library, which needs no
``metadata.yaml``), ``"lerobot"`` (a LeRobot dataset root: a folder whose ``meta/info.json`` holds
a ``codebase_version``; see ``lerobot``).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from sketchify.episodes.errors import RecordingError
from sketchify.episodes.lerobot import is_lerobot_root

FORMATS = ("ros1", "ros2-sqlite3", "ros2-mcap", "mcap", "lerobot")
RECORDING_SUFFIXES = (".bag", ".db3", ".mcap")
METADATA = "metadata.yaml"

ROS1_MAGIC = b"#ROSBAG V"
MCAP_MAGIC = b"\x89MCAP0\r\n"
SQLITE_MAGIC = b"SQLite format 3\x00"
ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"


def find_recordings(paths: Iterable[str | Path]) -> list[Path]:
    """The recordings named by ``paths``: files as given, directories searched recursively.

    A ROS 2 bag directory (one holding ``metadata.yaml``) is one recording, however many storage
    files it is split over; its members are not listed again. A ``metadata.yaml`` given directly
    stands for its directory. Files given directly are always listed (their content decides later
    whether they are a recording); inside directories only ``.bag``, ``.db3`` and ``.mcap`` files
    are. The result is sorted and free of duplicates.
    """
    found: set[Path] = set()
    for raw in paths:
        path = Path(raw)
        if not path.exists():
            raise RecordingError(path, "no such file or directory")
        if path.is_file() and path.name == METADATA:
            found.add(path.parent)
        elif path.is_file() or is_ros2_dir(path) or is_lerobot_root(path):
            found.add(path)
        else:
            found.update(_search(path))
    return sorted(found, key=lambda p: str(p))


def is_ros2_dir(path: Path) -> bool:
    return path.is_dir() and (path / METADATA).is_file()


def _search(root: Path) -> list[Path]:
    out: list[Path] = []
    for dirpath, dirnames, filenames in os.walk(root):
        here = Path(dirpath)
        if METADATA in filenames or ("meta" in dirnames and is_lerobot_root(here)):
            out.append(here)
            dirnames[:] = []  # a bag directory's storage files belong to it
            continue
        dirnames.sort()
        out.extend(here / f for f in sorted(filenames) if f.endswith(RECORDING_SUFFIXES))
    return out


def detect_format(path: str | Path) -> str:
    """One of FORMATS, from the file's magic bytes (or a bag directory's metadata.yaml)."""
    path = Path(path)
    if is_lerobot_root(path):
        return "lerobot"
    if path.is_dir():
        return _ros2_dir_format(path)
    try:
        with path.open("rb") as f:
            head = f.read(16)
    except FileNotFoundError:
        raise RecordingError(path, "no such file or directory") from None
    except OSError as err:
        raise RecordingError(path, f"cannot open: {err.strerror or err}") from None
    if head.startswith(ROS1_MAGIC):
        version = head[len(ROS1_MAGIC) :].split(b"\n")[0].decode("ascii", "replace")
        if version != "2.0":
            raise RecordingError(path, f"ROS bag version {version} is not supported (only 2.0)")
        return "ros1"
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if head.startswith(SQLITE_MAGIC):
        return "ros2-sqlite3"
    if not head:
        raise RecordingError(path, "empty file")
    if head.startswith(ZSTD_MAGIC):
        raise RecordingError(path, "zstd-compressed file: give the ROS 2 bag directory it belongs to")
    raise RecordingError(path, "unknown format (not a ROS 1 bag, ROS 2 bag or MCAP file)")


def _ros2_dir_format(path: Path) -> str:
    meta = path / METADATA
    if not meta.is_file():
        raise RecordingError(path, f"directory without {METADATA} is not a ROS 2 bag")
    storage = None
    try:
        for line in meta.read_text(encoding="utf-8", errors="replace").splitlines():
            key, _, value = line.strip().partition(":")
            if key == "storage_identifier":
                storage = value.strip().strip("'\"")
                break
    except OSError as err:
        raise RecordingError(path, f"cannot read {METADATA}: {err.strerror or err}") from None
    if storage == "sqlite3":
        return "ros2-sqlite3"
    if storage == "mcap":
        return "ros2-mcap"
    if storage is None:
        raise RecordingError(path, f"{METADATA} has no storage_identifier: not rosbag2 metadata")
    raise RecordingError(path, f"ROS 2 storage plugin {storage!r} is not supported (sqlite3, mcap)")
