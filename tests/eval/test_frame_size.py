"""``eval`` renders at the frame size the checkpoint was trained on (issue 29, item 5)."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from eval.conftest import save_tiny_checkpoint
from sketchify.errors import UsageError
from sketchify.eval.config import EvalConfig
from sketchify.eval.evaluate import prepare


@pytest.fixture(scope="module")
def sized(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("sized")
    return {
        "sketch96": save_tiny_checkpoint(root / "s96.safetensors", "sketch", data={"frame_size": [96, 96]}),
        "image80": save_tiny_checkpoint(root / "i80.safetensors", "image", data={"frame_size": [80, 80]}),
        "image96": save_tiny_checkpoint(root / "i96.safetensors", "image", data={"frame_size": [96, 96]}),
        "wide": save_tiny_checkpoint(root / "w.safetensors", "sketch", data={"frame_size": [96, 128]}),
        "old": save_tiny_checkpoint(root / "old.safetensors", "sketch"),
    }


def _size(policy: Path, *others: Path, image_size: int | None = None) -> int:
    cfg = EvalConfig(policy=str(policy), baseline_policies=tuple(map(str, others)), image_size=image_size,
                     skills=("move_near",), episodes=1)
    return prepare(cfg).cfg.image_size


def test_no_image_size_renders_at_the_trained_size(sized) -> None:
    assert _size(sized["sketch96"]) == 96
    assert _size(sized["sketch96"], sized["image96"]) == 96
    assert _size(sized["old"]) == 128  # a checkpoint that does not say: the old default


def test_a_different_image_size_is_warned_about(sized, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="sketchify"):
        assert _size(sized["sketch96"], image_size=64) == 64
    assert [r.getMessage() for r in caplog.records] == [
        f"--image-size 64: {sized['sketch96']} was trained on 96x96 frames"]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="sketchify"):
        assert _size(sized["sketch96"], image_size=96) == 96
    assert not caplog.records


def test_policies_trained_at_different_sizes_need_image_size(sized) -> None:
    with pytest.raises(UsageError, match=r"different frame sizes \(.*s96.safetensors 96x96, .*i80.safetensors "
                                         r"80x80\): give --image-size"):
        _size(sized["sketch96"], sized["image80"])
    assert _size(sized["sketch96"], sized["image80"], image_size=80) == 80


def test_non_square_frames_are_refused(sized) -> None:
    from sketchify.eval.errors import EvalError

    with pytest.raises(EvalError, match="trained on 96x128 frames"):
        _size(sized["wide"])
