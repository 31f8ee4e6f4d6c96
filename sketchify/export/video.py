"""MP4 writing with PyAV: episodes back to back in one file, each at known timestamps.

Frame ``k`` of a file has pts ``k`` in a 1/fps time base, so an episode that starts at frame
``k0`` spans ``[k0 / fps, (k0 + n) / fps)``: LeRobot's ``from_timestamp`` / ``to_timestamp``.
Encoders run single-threaded with fixed options and the muxer in bitexact mode (no library
version strings), so the same frames give the same bytes.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from sketchify.export.errors import ExportError

os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its configuration banner otherwise


@dataclass(frozen=True)
class Codec:
    name: str  # the value of --vcodec and of info.json's video.codec
    encoder: str  # the FFmpeg encoder PyAV opens
    options: tuple[tuple[str, str], ...]
    bit_rate: int | None = None


# Quality chosen so that a relabel -> export -> read round trip stays above 35 dB PSNR on the
# simulator's images (docs/lerobot.md has the measurements).
CODECS = {
    "h264": Codec("h264", "libx264", (("crf", "14"), ("preset", "medium"), ("threads", "1"))),
    "av1": Codec("av1", "libsvtav1", (("crf", "20"), ("preset", "8"), ("svtav1-params", "lp=1"))),
    # MPEG-4 Part 2 has no CRF: a bit rate no small video reaches, with the quantiser capped.
    "mpeg4": Codec("mpeg4", "mpeg4", (("threads", "1"), ("qmin", "1"), ("qmax", "3")), 20_000_000),
}
PIX_FMT = "yuv420p"


class VideoFile:
    """One MP4 being written; ``add`` appends an episode's frames and returns its time span."""

    def __init__(self, path: Path, codec: Codec, fps: int, width: int, height: int) -> None:
        import av

        if width % 2 or height % 2:
            raise ExportError(f"{path}: frames of {width}x{height}: {PIX_FMT} video needs even sizes")
        self.path, self.fps, self.frames, self.payload = path, fps, 0, 0
        self.size = (width, height)
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._c = av.open(str(path), "w", format="mp4", container_options={"fflags": "+bitexact"})
            s = self._c.add_stream(codec.encoder, rate=fps)
        except (av.FFmpegError, ValueError) as err:
            raise ExportError(f"{path}: cannot open a {codec.name} encoder ({codec.encoder}): {err}") from None
        s.width, s.height, s.pix_fmt = width, height, PIX_FMT
        s.time_base = Fraction(1, fps)
        s.options = dict(codec.options)
        s.codec_context.flags |= av.codec.context.Flags.bitexact
        if codec.bit_rate is not None:
            s.codec_context.bit_rate = codec.bit_rate
        self._s = s

    def add(self, frames: list[np.ndarray]) -> tuple[float, float]:
        """Append uint8 (H, W, 3) RGB frames; their [from, to) timestamps in seconds."""
        import av

        start = self.frames
        for rgb in frames:
            if (rgb.shape[1], rgb.shape[0]) != self.size:
                raise ExportError(f"{self.path}: a {rgb.shape[1]}x{rgb.shape[0]} frame in a {self.size[0]}x{self.size[1]} video")
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
            frame.pts = self.frames
            self.frames += 1
            self._mux(self._s.encode(frame))
        return start / self.fps, self.frames / self.fps

    def _mux(self, packets: Any) -> None:
        for p in packets:
            self.payload += p.size
            self._c.mux(p)

    def bytes_written(self) -> int:
        """Encoded bytes so far (the muxer buffers, so the file on disk lags behind)."""
        return self.payload

    def close(self) -> None:
        self._mux(self._s.encode())
        self._c.close()
