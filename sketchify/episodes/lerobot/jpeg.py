"""Decoded video frames -> JPEG bytes, deterministically, from the video's own YUV planes
where JPEG's colour model fits them."""

from __future__ import annotations

from typing import Any

import numpy as np

from sketchify.episodes.errors import RecordingError

# Planar 8-bit YCbCr formats -> whether their samples are full range (the ``yuvj`` ones).
_PLANAR_YUV = {
    "yuv420p": False, "yuv422p": False, "yuv444p": False,
    "yuvj420p": True, "yuvj422p": True, "yuvj444p": True,
}  # fmt: skip
# AVColorSpace values JPEG's (JFIF) BT.601 matrix fits: BT470BG, SMPTE170M, and unspecified,
# which swscale (PyAV's to_ndarray) also converts as BT.601.
_BT601 = (5, 6, 2)
_RANGE_FULL = 2  # AVCOL_RANGE_JPEG
# Limited range (luma 16..235, chroma 16..240) -> JFIF's full range, as swscale expands it.
_LUMA_FULL = np.clip(np.round((np.arange(256) - 16) * 255 / 219), 0, 255).astype(np.uint8)
_CHROMA_FULL = np.clip(np.round((np.arange(256) - 128) * 255 / 224 + 128), 0, 255).astype(np.uint8)


def jfif_planes(frame: Any, crop: tuple[int, int] | None) -> list[np.ndarray] | None:
    """A decoded frame's Y, Cb, Cr planes as JFIF stores them (full range, BT.601), or None when
    its pixel format or colour matrix needs a conversion through RGB.

    JPEG holds YCbCr 4:2:0 itself, so encoding the video's own planes skips two colour
    conversions (YUV -> RGB, then RGB -> YCbCr inside the encoder) and the chroma resampling.
    """
    import cv2

    full = _PLANAR_YUV.get(frame.format.name)
    space = getattr(frame, "colorspace", None)  # an older PyAV without colour tags: through RGB
    if full is None or space is None or int(space) not in _BT601:
        return None
    full = full or int(frame.color_range) == _RANGE_FULL
    h, w = crop if crop is not None else (frame.height, frame.width)
    chroma = frame.planes[1]
    sy = 1 if chroma.height == frame.height else 2  # chroma subsampling of this format
    sx = 1 if chroma.width == frame.width else 2
    out = []
    for i, plane in enumerate(frame.planes[:3]):
        rows = np.frombuffer(plane, np.uint8).reshape(plane.height, plane.line_size)
        view = rows[:h, :w] if i == 0 else rows[: -(-h // sy), : -(-w // sx)]  # (H/s, W/s)
        out.append(view if full else cv2.LUT(view, _LUMA_FULL if i == 0 else _CHROMA_FULL))
    out[0] = _whole_chroma_blocks(out[0], sy, sx)
    return out


def _whole_chroma_blocks(luma: np.ndarray, sy: int, sx: int) -> np.ndarray:
    """``luma`` as a view into rows and columns padded to whole chroma samples (edges repeated).

    libjpeg-turbo reads the luma plane to the next multiple of the chroma subsampling: given an
    odd-sized plane it reads a row past its end (other bytes every run) or a column of the row
    padding, and the JPEG bytes change with them.
    """
    h, w = luma.shape
    ph, pw = -(-h // sy) * sy, -(-w // sx) * sx
    if (ph, pw) == (h, w):
        return luma
    return np.pad(luma, ((0, ph - h), (0, pw - w)), mode="edge")[:h, :w]


class JpegEncoder:
    """Decoded frames -> JPEG bytes, deterministically (same pixels, same bytes).

    libjpeg-turbo (simplejpeg) with fixed parameters: 4:2:0 (4:2:2 / 4:4:4 for such video), the
    accurate integer DCT, the given quality. Frames in a BT.601 planar YUV format (what video
    encoders write unless told otherwise) are encoded from their own planes; others (BT.709-tagged, 10-bit, RGB ...) go
    through PyAV's conversion to RGB first. Encoding runs on one helper thread (PyAV and
    libjpeg-turbo release the GIL), overlapping the decoding of the next frames; at most
    ``AHEAD`` frames wait, so the decoder never runs far ahead holding decoded frames.
    """

    AHEAD = 8

    def __init__(self, quality: int) -> None:
        from collections import deque
        from concurrent.futures import ThreadPoolExecutor

        try:
            import simplejpeg
        except ImportError as err:
            raise RecordingError("simplejpeg", f"cannot JPEG-encode video frames: {err}") from None
        self._simplejpeg = simplejpeg
        self.quality = int(quality)
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sketchify-jpeg")
        self._waiting: deque[Any] = deque()

    def submit(self, frame: Any, crop: tuple[int, int] | None) -> Any:
        while len(self._waiting) >= self.AHEAD:
            self._waiting.popleft().result()
        job = self._pool.submit(self.encode, frame, crop)
        self._waiting.append(job)
        return job

    def encode(self, frame: Any, crop: tuple[int, int] | None) -> bytes:
        """``crop``: (height, width) of the top-left part to keep (our exporter pads smaller
        frames onto the dataset's canvas)."""
        planes = jfif_planes(frame, crop)
        if planes is not None:
            return self._simplejpeg.encode_jpeg_yuv_planes(*planes, quality=self.quality)
        rgb = frame.to_ndarray(format="rgb24")
        if crop is not None:
            rgb = rgb[: crop[0], : crop[1]]
        return self._simplejpeg.encode_jpeg(
            np.ascontiguousarray(rgb), self.quality, colorspace="RGB", colorsubsampling="420"
        )

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
