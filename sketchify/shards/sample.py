"""ShardSample: one episode as stored in a WebDataset shard (docs/design.md, "Shards")."""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sketchify.shards.errors import ShardError

# WebDataset splits a member name at its first dot into key and extension, and "/" would make a
# directory in the tar, so a key is letters, digits, "_" and "-" only.
_KEY = re.compile(r"^[A-Za-z0-9_-]+$")
OBS_EXTS = ("jpg", "png")


def check_key(key: str) -> str:
    """``key`` if it is safe as a WebDataset sample key, else ShardError."""
    if not isinstance(key, str) or not _KEY.match(key):
        raise ShardError(f"sample key {key!r} is not safe (letters, digits, '_' and '-' only)")
    return key


@dataclass(frozen=True, eq=False)
class ShardSample:
    """The members of one sample, decoded only as far as numpy (images stay encoded bytes).

    ``obs`` holds one (extension, bytes) per camera frame, in frame order; ``goal`` is the raw
    hindsight goal as JPEG, ``sketch`` the goal as the policy sees it (output of A) as PNG.

    A sample of several cameras also has ``views``: each camera's frames by camera name
    (members ``obs.<camera>.NNNN.jpg``, frame t of every camera at ``timestamps[t]``), and
    ``goal_camera``, the one whose frame made the goal; its frames are ``obs`` too, so a reader
    of one camera reads such a sample unchanged. A one-camera sample has no views.
    """

    key: str
    meta: dict[str, Any]
    goal: bytes  # JPEG
    sketch: bytes  # PNG
    actions: np.ndarray  # float32 (T, A)
    timestamps: np.ndarray  # int64 (T,)
    obs: tuple[tuple[str, bytes], ...]
    state: np.ndarray | None = None  # float32 (T, S)
    views: Mapping[str, tuple[tuple[str, bytes], ...]] = field(default_factory=dict)
    goal_camera: str | None = None

    def __post_init__(self) -> None:
        check_key(self.key)
        if self.views:
            self._check_views()
        t = len(self.obs)
        actions = np.asarray(self.actions)
        if actions.dtype != np.float32 or actions.ndim != 2 or actions.shape[0] != t:
            raise ShardError(
                f"{self.key}: actions must be float32 ({t}, A), got {actions.dtype} {actions.shape}"
            )
        stamps = np.asarray(self.timestamps)
        if stamps.dtype != np.int64 or stamps.shape != (t,):
            raise ShardError(
                f"{self.key}: timestamps must be int64 ({t},), got {stamps.dtype} {stamps.shape}"
            )
        if self.state is not None:
            state = np.asarray(self.state)
            if state.dtype != np.float32 or state.ndim != 2 or state.shape[0] != t:
                raise ShardError(f"{self.key}: state must be float32 ({t}, S)")
        for ext, data in self.obs:
            if ext not in OBS_EXTS:
                raise ShardError(f"{self.key}: frame extension {ext!r} not in {OBS_EXTS}")
            if not isinstance(data, bytes):
                raise ShardError(f"{self.key}: frame data must be bytes")
        object.__setattr__(self, "obs", tuple((e, bytes(d)) for e, d in self.obs))

    def _check_views(self) -> None:
        views = {str(c): tuple((e, bytes(d)) for e, d in frames) for c, frames in self.views.items()}
        for camera, frames in views.items():
            if not _KEY.match(camera):
                raise ShardError(f"{self.key}: camera name {camera!r} is not safe (letters, digits, '_' and '-' only)")
            if len(frames) != len(views[next(iter(views))]):
                raise ShardError(f"{self.key}: cameras with different frame counts ({', '.join(f'{c} {len(f)}' for c, f in views.items())})")
        if self.goal_camera not in views:
            raise ShardError(f"{self.key}: goal camera {self.goal_camera!r} not among its cameras ({', '.join(views)})")
        if not self.obs:
            object.__setattr__(self, "obs", views[self.goal_camera])
        elif tuple(self.obs) != views[self.goal_camera]:
            raise ShardError(f"{self.key}: obs are not the goal camera {self.goal_camera}'s frames")
        object.__setattr__(self, "views", views)

    def __len__(self) -> int:
        return len(self.obs)

    @property
    def cameras(self) -> tuple[str, ...]:
        """The camera names of a several-camera sample, in member order; () for one camera."""
        return tuple(self.views)

    def camera_frame_rgb(self, camera: str, index: int) -> np.ndarray:
        """Frame ``index`` of ``camera`` decoded to uint8 (H, W, 3) RGB."""
        if camera not in self.views:
            raise ShardError(f"{self.key}: no camera {camera!r} (cameras: {', '.join(self.views) or 'one, unnamed'})")
        return _decode(self.views[camera][index][1])

    def frame_rgb(self, index: int) -> np.ndarray:
        """Frame ``index`` decoded to uint8 (H, W, 3) RGB."""
        return _decode(self.obs[index][1])

    def goal_rgb(self) -> np.ndarray:
        return _decode(self.goal)

    def sketch_rgb(self) -> np.ndarray:
        return _decode(self.sketch)


def _decode(data: bytes) -> np.ndarray:
    from sketchify.episodes.images import decode_compressed

    return decode_compressed(data)
