"""Pixel conversion and time alignment, on their own."""

from __future__ import annotations

import numpy as np
import pytest
import recordings as R

from sketchify.episodes import align as al
from sketchify.episodes.errors import ImageDecodeError
from sketchify.episodes.images import compressed_format, raw_to_rgb
from sketchify.episodes.messages import get_path, ros2_type, vector_of


def test_raw_checks_before_touching_pixels():
    data = R.rgb(0).tobytes()
    with pytest.raises(ImageDecodeError, match="pixel limit"):
        raw_to_rgb("rgb8", R.W, R.H, R.W * 3, data, max_pixels=R.W * R.H - 1)
    with pytest.raises(ImageDecodeError, match="needs"):
        raw_to_rgb("rgb8", R.W, R.H + 1, R.W * 3, data)
    with pytest.raises(ImageDecodeError, match="shorter"):
        raw_to_rgb("rgb8", R.W, R.H, R.W * 3 - 1, data)
    with pytest.raises(ImageDecodeError, match="unsupported raw image encoding 'yuv420'"):
        raw_to_rgb("yuv420", R.W, R.H, 0, data)
    # step 0 = tightly packed; the result owns its memory (not a view of the message)
    out = raw_to_rgb("rgb8", R.W, R.H, 0, data)
    np.testing.assert_array_equal(out, R.rgb(0))
    assert out.flags.owndata and out.flags.writeable


def test_compressed_format_magic_wins_over_the_format_string():
    png = R.encode(R.rgb(1), ".png")
    assert compressed_format("jpeg", png) == "png"
    assert compressed_format("rgb8; jpeg compressed bgr8", R.encode(R.rgb(1), ".jpg")) == "jpeg"
    with pytest.raises(ImageDecodeError, match="compressedDepth"):
        compressed_format("16UC1; compressedDepth png", b"\x00" * 12 + png)
    with pytest.raises(ImageDecodeError, match="empty"):
        compressed_format("jpeg", b"")


def test_align_nearest_previous_and_skew():
    frames = np.array([0, 100, 200, 300], np.int64)
    stream = np.array([10, 150, 400], np.int64)
    idx, ok = al.align(frames, stream, "nearest", 60)
    assert idx.tolist() == [0, 1, 1, 2] and ok.tolist() == [True, True, True, False]
    idx, ok = al.align(frames, stream, "previous", 60)
    assert ok.tolist() == [False, False, True, False] and idx[2] == 1
    idx, ok = al.align(frames, np.array([50], np.int64), "nearest", 50)  # a tie goes to the earlier
    assert ok.tolist() == [True, True, False, False]
    assert not al.align(frames, np.zeros(0, np.int64), "nearest", 10**9)[1].any()


def test_segments_and_instruction_choice():
    t = np.array([0, 1, 2, 10, 11, 30], np.int64)
    assert [s.tolist() for s in al.segments(t, "gap", 5)] == [[0, 1, 2], [3, 4], [5]]
    assert [s.tolist() for s in al.segments(t, "topic", 0, np.array([1, 11]))] == [[0], [1, 2, 3], [4, 5]]
    assert [s.tolist() for s in al.segments(t, "file")] == [list(range(6))]
    texts = np.array([-5, 3, 12], np.int64)
    assert al.pick_instruction(texts, 0, 10) == 1  # published inside the episode
    assert al.pick_instruction(texts, 4, 10) == 1  # the latest before, still in force
    assert al.pick_instruction(texts, -10, -6) is None


def test_derived_angles_wrap():
    state = np.array([[0.0, 3.0], [1.0, -3.0]])
    out = al.derive_actions(state, np.array([False, True]))
    np.testing.assert_allclose(out, [[1.0, 2 * np.pi - 6.0], [0.0, 0.0]])


def test_message_helpers():
    assert ros2_type("sensor_msgs/Image") == "sensor_msgs/msg/Image"
    assert ros2_type("foxglove.RawImage") == "foxglove.RawImage"
    msg = {"cmd": {"joints": [1, 2, 3], "grip": {"x": 0.5}}}
    assert get_path(msg, "cmd.joints.1") == 2
    values, names = vector_of(msg, "json", "cmd")
    assert values.tolist() == [1, 2, 3, 0.5] and names == ("joints.0", "joints.1", "joints.2", "grip.x")
    with pytest.raises(KeyError):
        get_path(msg, "cmd.nope")


def test_image_helpers_import_without_the_readers():
    """translate and annotate use episodes.images alone; the readers load on first use."""
    import subprocess
    import sys

    code = (
        "import sys, sketchify.episodes.images, sketchify.episodes as e\n"
        "assert 'sketchify.episodes.reader' not in sys.modules\n"
        "assert callable(e.open_episodes) and 'sketchify.episodes.reader' in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
