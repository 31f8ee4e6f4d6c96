"""One video file's decoded frames, read forward, and the matching of rows to frames."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from sketchify.episodes.lerobot.errors import EpisodeFailure
from sketchify.episodes.lerobot.metadata import one_line
from sketchify.pools import usable_cores


class VideoFrames:
    """Decoded frames of one video file, read forward; seeks only when an episode starts
    somewhere the decoder has not reached (or has passed)."""

    # FFmpeg's frame threads decode faster only with cores to spare: on fewer than 4 the JPEG
    # thread needs the other core, and frame threading only adds work (PyAV's default: slices).
    THREAD_TYPE: str | None = "AUTO" if usable_cores() >= 4 else None

    def __init__(self, path: Path) -> None:
        import av

        self.path = path
        try:
            self.container = av.open(str(path))
            self.stream = self.container.streams.video[0]
        except (av.FFmpegError, IndexError, OSError) as err:
            raise EpisodeFailure(path, f"cannot open video: {one_line(err)}") from None
        if self.THREAD_TYPE is not None:
            self.stream.thread_type = self.THREAD_TYPE
        # LeRobot's timestamps count from the video's first frame; a muxer that starts the
        # stream later (B-frame delay without an edit list) shifts every frame by start_time.
        start = self.stream.start_time
        self.origin = float(start * self.stream.time_base) if start and start > 0 else 0.0
        self._iter: Iterator[Any] | None = None
        self._pending: Any = None  # a frame read past the last episode's end
        self.codec = self.stream.codec_context.name

    def close(self) -> None:
        self.container.close()

    def span(self, start_s: float, stop_s: float | None, half: float, convert: Any) -> list[tuple[float, Any]]:
        """(time, convert(frame)) of every frame with start - half <= time < stop (None: to the
        end of the file). The first frame at or past ``stop_s`` is kept for the next call.

        Frames are converted as they are decoded: a decoded frame held back pins a decoder
        buffer, and converting a frame while it is still in cache is several times faster.
        """
        import av

        lo = start_s - half
        out: list[tuple[float, Any]] = []
        pending = self._pending
        if self._iter is None or pending is None or not lo - 2.0 <= pending[0] <= start_s + half:
            self._seek(start_s)
            pending = None
        try:
            self._pending = None
            if pending is not None and pending[0] >= lo:
                if stop_s is not None and pending[0] >= stop_s:  # not this segment's either
                    self._pending = pending
                    return out
                out.append((pending[0], convert(pending[1])))
            assert self._iter is not None
            for frame in self._iter:
                if frame.time is None:
                    raise EpisodeFailure(self.path, "a video frame without a timestamp (pts)")
                t = float(frame.time)
                if t < lo:
                    continue
                if stop_s is not None and t >= stop_s:
                    self._pending = (t, frame)  # the next episode's first frame
                    break
                out.append((t, convert(frame)))
        except (av.FFmpegError, OSError) as err:  # a truncated or corrupt file
            raise EpisodeFailure(self.path, f"corrupt or truncated video: {one_line(err)}") from None
        return out

    def _seek(self, start_s: float) -> None:
        import av

        try:
            if start_s > 0:
                self.container.seek(int(start_s / self.stream.time_base), stream=self.stream, backward=True)
            else:
                self.container.seek(0, stream=self.stream)
        except (av.FFmpegError, OSError) as err:
            raise EpisodeFailure(self.path, f"cannot seek to {start_s:.3f} s: {one_line(err)}") from None
        self._iter = iter(self.container.decode(self.stream))


def match_frames(
    frames: list[tuple[float, Any]], targets: np.ndarray, half: float, where: Path, ep: int, spare: int = 0
) -> list[Any]:
    """For each target time the nearest decoded frame, which must lie within half a frame.

    Up to ``spare`` trailing targets past the last frame may have none (a video a frame or two
    short): the list then stops before them. Any other target without a frame fails the episode.
    """
    if not frames:
        raise EpisodeFailure(where, f"episode {ep}: no video frames at {targets[0]:.3f} s or after (video shorter than the episode)")
    times = np.asarray([t for t, _ in frames])
    pos = np.clip(np.searchsorted(times, targets), 1, len(times) - 1) if len(times) > 1 else np.zeros(len(targets), int)
    if len(times) > 1:
        left = times[pos - 1]
        pos = np.where(np.abs(targets - left) <= np.abs(times[pos] - targets), pos - 1, pos)
    err = np.abs(times[pos] - targets)
    bad = np.flatnonzero(err > half + 1e-6)
    if bad.size:
        k = int(bad[0])
        trailing = bad.size == len(targets) - k and targets[k] > times[-1]
        if not trailing or bad.size > spare or k == 0:
            raise EpisodeFailure(
                where,
                f"episode {ep}: no frame within half a frame of {targets[k]:.4f} s (row {k} of {len(targets)}; "
                f"video frames {times[0]:.3f}..{times[-1]:.3f} s): video shorter than the episode",
            )
        pos = pos[:k]
    return [frames[int(i)][1] for i in pos]


def spare_rows(length: int) -> int:
    """Trailing rows an episode may lose to a short video: 2 frames, or 1% of a long episode."""
    return max(2, length // 100)
