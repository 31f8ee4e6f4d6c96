"""The in-memory Episode every stage after ingest consumes (docs/design.md, "Episode")."""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sketchify.episodes.errors import EpisodeError

COMPRESSED_FORMATS = ("jpeg", "png")
_SAFE_ID = re.compile(r"^[A-Za-z0-9_-]+$")


def safe_id(text: str) -> str:
    """``text`` made safe as a file name and a WebDataset key (no dots, no separators)."""
    cleaned = re.sub(r"[^A-Za-z0-9_-]+", "_", text).strip("_")
    return cleaned or "episode"


@dataclass(frozen=True, eq=False)
class Frame:
    """One camera frame.

    Compressed frames keep the recording's bytes untouched (``data``) so shards can copy them byte
    for byte; they are decoded only when pixels are needed. Raw frames carry ``pixels``.
    """

    format: str  # "jpeg" | "png" | "raw"
    data: bytes | None = None
    pixels: np.ndarray | None = None  # uint8 (H, W, 3) RGB, only for "raw"

    def __post_init__(self) -> None:
        if self.format in COMPRESSED_FORMATS:
            if not isinstance(self.data, bytes | bytearray | memoryview):
                raise EpisodeError(f"{self.format} frame without bytes")
            object.__setattr__(self, "data", bytes(self.data))
        elif self.format == "raw":
            px = self.pixels
            if px is None or px.dtype != np.uint8 or px.ndim != 3 or px.shape[2] != 3:
                raise EpisodeError("raw frame must be uint8 (H, W, 3) RGB")
        else:
            raise EpisodeError(f"unknown frame format {self.format!r}")

    @property
    def is_compressed(self) -> bool:
        return self.format in COMPRESSED_FORMATS

    def rgb(self, max_pixels: int | None = None) -> np.ndarray:
        """Decoded uint8 (H, W, 3) RGB pixels."""
        if self.pixels is not None:
            return self.pixels
        from sketchify.episodes.images import decode_compressed

        assert self.data is not None
        return decode_compressed(self.data, max_pixels=max_pixels)


@dataclass(frozen=True, eq=False)
class Episode:
    """One demonstration: T camera frames with the actions (and state) aligned to them.

    ``stamps_ns`` are int64 nanoseconds of the camera frames; ``actions[t]`` is the action taken
    at frame t. ``meta`` carries provenance (image topic, time source, dropped-frame counts, ...).
    """

    id: str
    source: tuple[str, ...]
    stamps_ns: np.ndarray  # int64 (T,)
    frames: tuple[Frame, ...]
    actions: np.ndarray  # float32 (T, A)
    action_names: tuple[str, ...]
    state: np.ndarray | None = None  # float32 (T, S)
    state_names: tuple[str, ...] = ()
    instruction: str | None = None
    meta: Mapping[str, Any] = field(default_factory=dict)
    # Several cameras: every camera's frames by camera name (``pipeline.camera_name``), frame t of
    # each at stamps_ns[t]; ``frames`` is the goal camera's (``goal_camera``). Empty: one camera.
    views: Mapping[str, tuple[Frame, ...]] = field(default_factory=dict)
    goal_camera: str | None = None

    def __post_init__(self) -> None:
        if not _SAFE_ID.match(self.id):
            raise EpisodeError(f"episode id {self.id!r} is not a safe key (letters, digits, _ -)")
        t = len(self.frames)
        stamps = np.asarray(self.stamps_ns)
        if stamps.dtype != np.int64 or stamps.shape != (t,):
            raise EpisodeError(f"{self.id}: stamps_ns must be int64 ({t},), got {stamps.dtype} {stamps.shape}")
        actions = np.asarray(self.actions)
        if actions.dtype != np.float32 or actions.ndim != 2 or actions.shape[0] != t:
            raise EpisodeError(f"{self.id}: actions must be float32 ({t}, A), got {actions.dtype} {actions.shape}")
        if len(self.action_names) != actions.shape[1]:
            raise EpisodeError(
                f"{self.id}: {len(self.action_names)} action names for {actions.shape[1]} dims"
            )
        if self.state is not None:
            state = np.asarray(self.state)
            if state.dtype != np.float32 or state.ndim != 2 or state.shape[0] != t:
                raise EpisodeError(f"{self.id}: state must be float32 ({t}, S)")
        object.__setattr__(self, "source", tuple(str(s) for s in self.source))
        object.__setattr__(self, "frames", tuple(self.frames))
        if self.views:
            views = {str(k): tuple(v) for k, v in self.views.items()}
            for name, frames in views.items():
                if not _SAFE_ID.match(name):
                    raise EpisodeError(f"{self.id}: camera name {name!r} is not safe (letters, digits, _ -)")
                if len(frames) != t:
                    raise EpisodeError(f"{self.id}: camera {name} has {len(frames)} frames, the episode {t}")
            if self.goal_camera not in views:
                raise EpisodeError(f"{self.id}: goal camera {self.goal_camera!r} not among its cameras ({', '.join(views)})")
            if views[self.goal_camera] != self.frames:
                raise EpisodeError(f"{self.id}: frames are not the goal camera {self.goal_camera}'s")
            object.__setattr__(self, "views", views)
        elif self.goal_camera is not None:
            raise EpisodeError(f"{self.id}: goal camera {self.goal_camera!r} without views")

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def cameras(self) -> tuple[str, ...]:
        """The camera names of a several-camera episode, as its reader listed them; () for one."""
        return tuple(self.views)

    @property
    def action_dim(self) -> int:
        return int(self.actions.shape[1])

    def goal_index(self, frame: int = -1) -> int:
        """The index of the hindsight goal frame (``goal.frame`` of the pipeline; -1 = last)."""
        n = len(self.frames)
        index = frame if frame >= 0 else n + frame
        if not 0 <= index < n:
            raise EpisodeError(f"{self.id}: goal frame {frame} outside {n} frames")
        return index
