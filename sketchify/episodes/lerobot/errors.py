"""The errors of the LeRobot reader: a camera or action that cannot be chosen, one bad episode."""

from __future__ import annotations

from pathlib import Path

from sketchify.episodes.errors import RecordingError


class LeRobotTopicError(RecordingError):
    """The camera key or action feature cannot be chosen (a warning for ``inspect``)."""



class EpisodeFailure(RecordingError):
    """One episode of a dataset cannot be read; the others can. ``episode``: its id, once known."""

    def __init__(self, path: str | Path, reason: str, episode: str | None = None) -> None:
        super().__init__(path, reason)
        self.episode = episode
