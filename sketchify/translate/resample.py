"""PIL's bicubic resize, reimplemented bit for bit on uint8 arrays.

PhotoSketch resizes its input with ``Image.resize((256, 256), Image.BICUBIC)`` and its output back
the same way, so matching its sketches to within a gray level needs the same resampler, not
OpenCV's ``INTER_CUBIC`` (a = -0.75, no widening of the kernel when shrinking: on a 640x480
photo shrunk to 256x256 it differs from PIL by up to ~20 gray levels at edges).

Pillow's algorithm (``libImaging/Resample.c``), which this follows exactly:

- a separable convolution, horizontal pass first, then vertical (Pillow >= 13: vertical first
  when height shrinks by more than twice as many pixels as width); the intermediate is uint8;
- cubic kernel with a = -0.5 and support 2, stretched by ``scale = in / out`` when shrinking;
- each output's weights are normalized to sum 1 in float64, then turned into fixed point with 22
  fractional bits (rounded half away from zero); sums start at 2**21 and are shifted down and
  clipped to 0..255.

Integer accumulation makes the result independent of summation order, so float64 sums of the
banded weights times the pixels, one tap at a time over the whole image, reproduce it exactly,
in a few milliseconds. numpy only: the torch-free ``translate`` (``engine.py``) resizes with it.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

PRECISION_BITS = 32 - 8 - 2
_A = -0.5  # PIL's bicubic "a"
_SUPPORT = 2.0


def _cubic(x: np.ndarray) -> np.ndarray:
    """PIL's bicubic_filter, the same float64 operations in the same order."""
    x = np.abs(x)
    near = ((_A + 2.0) * x - (_A + 3.0)) * x * x + 1
    far = (((x - 5) * x + 8) * x - 4) * _A
    return np.where(x < 1.0, near, np.where(x < 2.0, far, 0.0))


@lru_cache(maxsize=64)
def coefficients(in_size: int, out_size: int) -> tuple[np.ndarray, np.ndarray]:
    """(first input index per output (out,), int32 fixed-point weights (out, ksize))."""
    scale = in_size / out_size
    filterscale = max(scale, 1.0)
    support = _SUPPORT * filterscale
    ksize = math.ceil(support) * 2 + 1
    center = (np.arange(out_size, dtype=np.float64) + 0.5) * scale
    # C's (int) cast truncates toward zero; both ends are then clamped to the image
    xmin = np.maximum(np.trunc(center - support + 0.5), 0).astype(np.int64)
    xmax = np.minimum(np.trunc(center + support + 0.5), in_size).astype(np.int64) - xmin
    taps = np.arange(ksize, dtype=np.int64)
    w = _cubic(((taps[None, :] + xmin[:, None]) - center[:, None] + 0.5) * (1.0 / filterscale))
    w = np.where(taps[None, :] < xmax[:, None], w, 0.0)
    total = np.cumsum(w, axis=1)[:, -1:]  # sequential sum, as the C loop adds them
    w = np.divide(w, total, out=w.copy(), where=total != 0.0)
    fixed = np.where(
        w < 0, np.trunc(-0.5 + w * (1 << PRECISION_BITS)), np.trunc(0.5 + w * (1 << PRECISION_BITS))
    )
    return xmin, fixed.astype(np.int32)


def _pass(x: np.ndarray, out_size: int) -> np.ndarray:
    """Resample axis 0 of int32 pixels (in, M) -> (out, M), exactly as PIL's int32 loop.

    The same integer sums (pixel times fixed-point weight, from 2**21), shifted down with the
    sign (a floor) and clipped: integer addition is exact in any order, so a whole tap at a time.
    """
    xmin, k = coefficients(x.shape[0], out_size)
    last = x.shape[0] - 1
    acc = np.full((out_size, x.shape[1]), 1 << (PRECISION_BITS - 1), np.int32)
    tmp = np.empty_like(acc)
    for t in range(k.shape[1]):
        w = k[:, t]
        if not w.any():
            continue
        # taps past the image's end have weight 0 (coefficients clears them): read any pixel
        np.take(x, np.minimum(xmin + t, last), axis=0, out=tmp)
        tmp *= w[:, None]
        acc += tmp
    acc >>= PRECISION_BITS
    return np.clip(acc, 0, 255, out=acc)


PASS_ORDERS = ("pillow13", "horizontal")


def pass_order(resize: str) -> str:
    """The pass order of a checkpoint's ``preprocess.resize``: ``bicubic-pillow12`` is Pillow 4
    to 12's (always horizontal first), ``bicubic`` Pillow 13's."""
    return "horizontal" if resize == "bicubic-pillow12" else "pillow13"


def vertical_first(h: int, w: int, height: int, width: int, order: str) -> bool:
    """Pillow >= 13 runs the vertical pass first when height shrinks by more than twice as many
    pixels as width does (python-pillow/Pillow#9549); Pillow 4 to 12 always go horizontal first."""
    if order not in PASS_ORDERS:
        raise ValueError(f"pass order must be one of {PASS_ORDERS}, not {order!r}")
    return order == "pillow13" and height < h and (h - height) > 2 * (w - width)


def resize_bicubic(
    image: np.ndarray, width: int, height: int, order: str = "pillow13"
) -> np.ndarray:
    """``PIL.Image.fromarray(image).resize((width, height), Image.BICUBIC)`` as an array.

    ``image``: uint8 (H, W) or (H, W, C). Returns the same layout at (height, width), always a
    new array. ``order="pillow13"`` matches Pillow >= 13 bit for bit, ``"horizontal"`` Pillow 4
    to 12 (PhotoSketch pins 5.0.0); they differ only when height shrinks much more than width.
    """
    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ValueError(f"expected a uint8 (H, W[, C]) array, got {image.dtype} {image.shape}")
    v_first = vertical_first(image.shape[0], image.shape[1], height, width, order)
    return _resize(image, width, height, v_first)


def _horizontal(x: np.ndarray, width: int) -> np.ndarray:  # (H, W, C) -> (H, width, C)
    h, w, c = x.shape
    cols = x.transpose(1, 0, 2).reshape(w, h * c).astype(np.int32)
    return _pass(cols, width).reshape(width, h, c).transpose(1, 0, 2)


def _vertical(x: np.ndarray, height: int) -> np.ndarray:  # (H, W, C) -> (height, W, C)
    h, w, c = x.shape
    rows = x.reshape(h, w * c).astype(np.int32)
    return _pass(rows, height).reshape(height, w, c)


def _resize(image: np.ndarray, width: int, height: int, v_first: bool) -> np.ndarray:
    gray = image.ndim == 2
    x = image[:, :, None] if gray else image  # (H, W, C)
    h, w, _ = x.shape
    if (h, w) == (height, width):
        return image.copy()
    # the intermediate image is whole pixels (uint8 in PIL), as _pass leaves it
    if v_first:
        x = _vertical(x, height)
    if w != width:
        x = _horizontal(x, width)
    if h != height and not v_first:
        x = _vertical(x, height)
    out = np.ascontiguousarray(x.astype(np.uint8))
    return out[:, :, 0].copy() if gray else out
