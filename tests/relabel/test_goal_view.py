"""[goal] view: every goal is made from a square of the goal frame at a set size, so T draws a
fixed camera's workspace at its own input size; the shards say so, a policy trained on them cuts
its goal crops from that square, and eval makes its goals the same way."""

from __future__ import annotations

import numpy as np
import pytest

from sketchify.errors import ConfigError
from sketchify.goals.augment import view_crop
from sketchify.pipeline import GoalConfig, Pipeline, pipeline_from_dict
from sketchify.policy.preprocess import centre_box, crop_resize, relative_to
from sketchify.relabel import RelabelConfig, relabel
from sketchify.shards import open_shards, read_manifest

VIEW = (0.25, 0.25, 0.5)


def _relabel(inputs, out, translator, pipeline: Pipeline):
    config = RelabelConfig(inputs=(str(inputs),), out=str(out), translator=str(translator), progress=False,
                           workers=1, episodes_per_shard=2, pipeline=pipeline)
    assert relabel(config).exit_code == 0
    return list(open_shards(out))


def test_goals_show_the_view_at_its_size_and_say_so(six_recordings, tmp_path, tiny_translator):
    plain = _relabel(six_recordings, tmp_path / "plain", tiny_translator, Pipeline())
    cut = Pipeline().replace(goal=GoalConfig(view=VIEW, size=48))
    viewed = _relabel(six_recordings, tmp_path / "view", tiny_translator, cut)
    import cv2

    for a, b in zip(plain, viewed, strict=True):
        sketch = cv2.imdecode(np.frombuffer(b.sketch, np.uint8), cv2.IMREAD_COLOR)
        goal = cv2.imdecode(np.frombuffer(b.goal, np.uint8), cv2.IMREAD_COLOR)
        assert sketch.shape[:2] == goal.shape[:2] == (48, 48)
        assert b.meta["goal"]["view"] == list(VIEW) and b.meta["goal"]["size"] == 48
        assert not b.meta["goal"]["copied"]
        # The frames and their stated size are the recording's, untouched.
        assert b.obs == a.obs and b.meta["image"]["width"] == a.meta["image"]["width"]
        # The image goal is the view of the frame's own goal image.
        full = cv2.imdecode(np.frombuffer(a.goal, np.uint8), cv2.IMREAD_COLOR)
        assert np.abs(goal.astype(int) - view_crop(full, VIEW, 48).astype(int)).mean() < 4  # JPEG's loss
        assert "view" not in a.meta["goal"]
    assert read_manifest(tmp_path / "view")["config"]["pipeline"]["goal"]["view"] == list(VIEW)
    # Outputs made without a view keep their bytes: the new keys are not echoed while unset.
    assert "view" not in Pipeline().to_dict()["goal"] and "size" not in Pipeline().to_dict()["goal"]


def test_a_policy_cuts_its_goal_crop_from_the_goal_view():
    """The policy's view (0.3, 0.3, 0.4) of the frame, seen in a goal that shows (0.25, 0.25, 0.5)
    of it at 48 px, is the same picture as cut from the whole frame."""
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (96, 96, 3), dtype=np.uint8)
    frame = np.repeat(np.repeat(frame[::8, ::8], 8, axis=0), 8, axis=1)  # 8 px blocks: resizing keeps them
    box = centre_box(1.0, (0.3, 0.3, 0.4))
    goal = view_crop(frame, VIEW, 48)  # 0.5 of 96 px: no resize
    a = crop_resize(frame, box, 16)
    b = crop_resize(goal, relative_to(VIEW, box), 16)
    assert np.array_equal(a, b)


@pytest.mark.parametrize("view", [(0.5, 0.5, 0.6), (0.0, 0.0, 0.0), (0.1, 0.1)])
def test_a_view_outside_the_frame_is_refused(view):
    with pytest.raises(ConfigError, match=r"goal\.view"):
        pipeline_from_dict({"goal": {"view": list(view)}})
