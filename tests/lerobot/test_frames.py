"""Video frames -> JPEG once (from the frame's own YUV planes when JPEG's colour model fits), and
the episodes read ahead of the caller on a helper thread."""

from __future__ import annotations

import threading
import time

import av
import numpy as np
import pytest

from sketchify.episodes.images import decode_compressed
from sketchify.episodes.lerobot import JpegEncoder, jfif_planes, read_ahead

H, W = 33, 47  # odd: chroma planes round up, and rows are padded to PyAV's line size


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return 99.0 if mse == 0 else float(10 * np.log10(255.0**2 / mse))


def _picture() -> np.ndarray:
    """Smooth, from black to white: a wrong range or matrix costs many dB, 4:2:0 costs few."""
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    grey = 255 * (xx + yy) / (H + W - 2)
    tint = 40 * np.sin(xx / 9.0) * np.sin(yy / 7.0)
    img = np.stack([grey + tint, grey - tint / 2, grey - tint], axis=-1)
    return np.clip(img, 0, 255).astype(np.uint8)


def _frame(fmt: str, colorspace: int | None = None, color_range: int | None = None) -> av.VideoFrame:
    frame = av.VideoFrame.from_ndarray(_picture(), format="rgb24").reformat(format=fmt)
    if colorspace is not None:
        frame.colorspace = colorspace
    if color_range is not None:
        frame.color_range = color_range
    return frame


# (pixel format, AVColorSpace, AVColorRange), whether its planes go to JPEG as they are
CASES = [
    ("yuv420p", None, None, True),  # unspecified: BT.601, limited range (what swscale assumes)
    ("yuv420p", 6, 1, True),  # SMPTE 170M, limited
    ("yuv420p", 5, 2, True),  # BT.470BG, full range
    ("yuvj420p", None, None, True),
    ("yuv444p", None, None, True),
    ("yuv422p", None, None, True),
    ("yuv420p", 1, 1, False),  # BT.709: another matrix, through RGB
    ("yuv420p10le", None, None, False),
    ("rgb24", None, None, False),
]


@pytest.mark.parametrize(("fmt", "space", "rng", "planar"), CASES)
@pytest.mark.parametrize("crop", [None, (31, 45)])
def test_jpeg_matches_pyavs_own_rgb_conversion(fmt, space, rng, planar, crop):
    frame = _frame(fmt, space, rng)
    assert (jfif_planes(frame, crop) is not None) == planar
    encoder = JpegEncoder(95)
    try:
        data = encoder.encode(frame, crop)
        # same pixels, same bytes: odd sizes make libjpeg-turbo read past a plane unless padded
        assert all(encoder.submit(frame, crop).result() == data for _ in range(20))
    finally:
        encoder.close()
    want = frame.to_ndarray(format="rgb24")  # what every consumer of the video sees
    if crop is not None:
        want = want[: crop[0], : crop[1]]
    got = decode_compressed(data)
    assert got.shape == want.shape
    # Limited-range planes encoded without expanding them would give ~25 dB here.
    assert psnr(got, want) > 40


def test_encoder_keeps_a_bounded_number_of_frames_waiting():
    encoder = JpegEncoder(90)
    frame = _frame("yuv420p")
    try:
        jobs = [encoder.submit(frame, None) for _ in range(3 * JpegEncoder.AHEAD)]
        assert sum(not j.done() for j in jobs) <= JpegEncoder.AHEAD
        assert len({j.result() for j in jobs}) == 1
    finally:
        encoder.close()


def test_read_ahead_keeps_order_and_bounds():
    made, taken = [], []

    def produce(i: int) -> int:
        made.append(i)
        return i * 10

    for i, r in enumerate(read_ahead(produce, range(20), depth=3, budget=1 << 30, size=lambda r: 1)):
        time.sleep(0.002)  # a slow consumer: the helper must wait for room
        assert len(made) - len(taken) <= 3 + 1  # 3 waiting, the one just handed out
        taken.append(r)
        assert r == i * 10
    assert taken == [i * 10 for i in range(20)]
    # budget: results of 100 "bytes" with 150 allowed -> at most two ahead
    made.clear()
    gen = read_ahead(produce, range(10), depth=8, budget=150, size=lambda r: 100)
    next(gen)
    time.sleep(0.05)
    assert len(made) <= 1 + 2
    gen.close()


def test_read_ahead_raises_the_producers_error_in_its_place():
    def produce(i: int) -> int:
        if i == 3:
            raise ValueError("item 3 is bad")
        return i

    got = []
    with pytest.raises(ValueError, match="item 3 is bad"):
        for r in read_ahead(produce, range(6), 2, 1 << 30, lambda r: 0):
            got.append(r)
    assert got == [0, 1, 2]


def test_closing_early_stops_the_helper_before_returning():
    made = []

    def produce(i: int) -> int:
        made.append(i)
        return i

    gen = read_ahead(produce, range(1000), 2, 1 << 30, lambda r: 0)
    assert [next(gen), next(gen)] == [0, 1]
    gen.close()
    assert not any(t.name == "sketchify-read-ahead" for t in threading.enumerate())
    n = len(made)
    time.sleep(0.02)
    assert len(made) == n <= 2 + 2 + 1


def test_a_reader_left_after_one_episode_stops_its_threads(tmp_path):
    from datasets import Spec, write_v3

    from sketchify.episodes.lerobot import DatasetReader
    from sketchify.pipeline import Pipeline

    root = write_v3(tmp_path / "demo", Spec(episodes=(4, 5, 6, 4), cameras=("cam",), episodes_per_file=2))
    with DatasetReader(root, Pipeline()) as reader:
        episodes = reader.read(None)
        assert len(next(episodes)) == 4  # the helper has gone on to the next episodes
    assert not any(t.name.startswith(("sketchify-read-ahead", "sketchify-jpeg")) for t in threading.enumerate())
    with DatasetReader(root, Pipeline()) as reader:  # a slice, read to the end
        assert [len(e) for e in reader.read((1, 3))] == [5, 6]
