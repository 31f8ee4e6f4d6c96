"""LeRobot datasets (v3.0 and v2.1) -> Episodes: a dataset root is one recording of many episodes.

A folder is a LeRobot dataset when ``meta/info.json`` holds a ``codebase_version``. Everything is
found through the metadata, never through file names (a v3.0 data or video file holds several
episodes back to back):

* **v3.0**: ``meta/episodes/**/*.parquet`` (one row per episode: ``length``, ``tasks``,
  ``data/chunk_index``, ``data/file_index``, ``dataset_from_index`` / ``dataset_to_index`` and per
  camera ``videos/<key>/chunk_index``, ``file_index``, ``from_timestamp``, ``to_timestamp``),
  ``meta/tasks.parquet``; file paths from the ``data_path`` / ``video_path`` templates.
* **v2.1**: ``meta/episodes.jsonl`` and ``meta/tasks.jsonl``, one data and one video file per
  episode, paths from the same templates with ``episode_chunk`` / ``episode_index``.

Reading an episode: its parquet rows (``timestamp``, the action feature, ``observation.state``),
then its camera's frames, decoded with PyAV from a seek to the episode's segment (episodes that
follow each other in one file are decoded on without seeking again). Each row is matched to the
frame nearest ``from_timestamp + timestamp``, within half a frame; a row without a frame means the
video is shorter than the episode. Frames are JPEG-encoded once, with ``output.jpeg_quality``
(libjpeg-turbo, fixed parameters: the same video gives the same bytes), from the video's own
YUV planes when JPEG's colour model fits them. Decoding, encoding and the caller's work on the
episodes it was given run on three threads.

Stamps are int nanoseconds: the ``sketchify.stamp_ns`` column when the dataset has one (written by
``sketchify export lerobot``: the original stamps), else ``timestamp`` rounded to the microsecond
(float32 seconds carry no more). A bad episode (missing or truncated video, missing columns, a
video shorter than the episode) is one failure; the dataset's other episodes are still read.
"""

from __future__ import annotations

from sketchify.episodes.lerobot.choice import Choice, choose, feature_names
from sketchify.episodes.lerobot.errors import EpisodeFailure, LeRobotTopicError
from sketchify.episodes.lerobot.inspect import inspect_dataset
from sketchify.episodes.lerobot.jpeg import JpegEncoder, jfif_planes
from sketchify.episodes.lerobot.metadata import (
    CAMERA_DTYPES,
    INFO,
    KEY_COLUMN,
    STAMP_COLUMN,
    EpisodeEntry,
    LeRobotDataset,
    VideoSpan,
    is_lerobot_root,
)
from sketchify.episodes.lerobot.readahead import read_ahead
from sketchify.episodes.lerobot.reader import DatasetReader, iter_dataset, read_dataset
from sketchify.episodes.lerobot.rows import Rows, episode_rows
from sketchify.episodes.lerobot.video import VideoFrames, match_frames, spare_rows

__all__ = [
    "CAMERA_DTYPES", "INFO", "KEY_COLUMN", "STAMP_COLUMN", "Choice", "DatasetReader", "EpisodeEntry",
    "EpisodeFailure", "JpegEncoder", "LeRobotDataset", "LeRobotTopicError", "Rows", "VideoFrames",
    "VideoSpan", "choose", "episode_rows", "feature_names", "inspect_dataset", "is_lerobot_root",
    "iter_dataset", "jfif_planes", "match_frames", "read_ahead", "read_dataset", "spare_rows",
]
