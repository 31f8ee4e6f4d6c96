"""Ingest: ROS 1 bags, ROS 2 bags, MCAP files and LeRobot datasets -> Episode.

``find_recordings(paths)`` lists the recordings under files and directories,
``read_recording(path, pipeline)`` reads one into its episodes, ``open_episodes(paths, pipeline,
on_error)`` streams the episodes of many (a bad file is reported, the rest are read) and
``inspect_recording(path, pipeline)`` describes one for ``sketchify inspect``.

Decisions worth knowing (details in the modules named):

* Formats are told by content (``formats``): a ``.mcap`` *file* is ``"mcap"`` whatever its
  profile, read with the ``mcap`` library, even one rosbag2 wrote; ROS 1 bags, ``.db3`` files and
  ROS 2 bag directories (``"ros2-sqlite3"`` / ``"ros2-mcap"``, split bags included) go through
  rosbags, with the bag's own type definitions and ROS1_NOETIC / ROS2_HUMBLE for the rest.
* A truncated MCAP (no footer) is refused, not read sequentially: its last frame, the hindsight
  goal, would be an arbitrary mid-task one. A complete MCAP without an index is read
  sequentially. Chunk CRCs and the summary CRC are checked (``sources``).
* Time (``align``): ``source.time = "header"`` uses the message's stamp, the log time for a
  message without one (or with a zero stamp). Streams whose stamps go backwards are sorted with
  a warning (an error under ``source.strict``). Actions and state are aligned to each camera
  frame (nearest / previous within ``max_skew_ms``); frames without are dropped and counted in
  ``meta["dropped_frames"]``. The instruction of an episode is the first one published inside it,
  else the latest before it.
* Episodes: ids are ``safe_id(stem)``, with ``_000``, ``_001``... when a recording is cut into
  several. A recording cut by gap or marker drops (and counts, and reports through
  ``on_error``) an episode shorter than ``min_frames``; a whole recording that short is an error.
* Images (``images``): JPEG / PNG bytes are passed through untouched, their size read from the
  header only (the pixel limit is checked before any decode). Raw images become RGB: mono16 keeps
  its high byte, 16UC1 (depth) is scaled per frame by its maximum, Bayer patterns are demosaiced.
* LeRobot datasets (``lerobot``): a folder whose ``meta/info.json`` holds ``codebase_version``
  (v3.0, v2.1) is one recording of many episodes, found through its metadata and the
  ``data_path`` / ``video_path`` templates; a bad episode (missing or truncated video, missing
  columns, a video shorter than the episode) is reported like a split recording's short one.
* ``inspect``: a file that cannot be read has ``error``; a readable one whose image or action
  topic cannot be chosen (none, or several) has ``warnings`` and no episodes.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sketchify.episodes.errors import EpisodeError, ImageDecodeError, RecordingError
    from sketchify.episodes.formats import FORMATS, detect_format, find_recordings
    from sketchify.episodes.model import Episode, Frame, safe_id
    from sketchify.episodes.reader import inspect_recording, open_episodes, read_recording

# name -> the module that defines it, imported on first use (PEP 562): ``translate`` and
# ``annotate`` need only ``episodes.images``, and the readers (rosbags, mcap, pyarrow, PyAV)
# would add ~60 ms to their start-up
_EXPORTS = {
    "EpisodeError": "errors",
    "ImageDecodeError": "errors",
    "RecordingError": "errors",
    "FORMATS": "formats",
    "detect_format": "formats",
    "find_recordings": "formats",
    "Episode": "model",
    "Frame": "model",
    "safe_id": "model",
    "inspect_recording": "reader",
    "open_episodes": "reader",
    "read_recording": "reader",
}

__all__ = [
    "FORMATS",
    "Episode",
    "EpisodeError",
    "Frame",
    "ImageDecodeError",
    "RecordingError",
    "detect_format",
    "find_recordings",
    "inspect_recording",
    "open_episodes",
    "read_recording",
    "safe_id",
]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value
