"""Wide starts: a seeded fraction of episodes starts the hand anywhere over the counter, and the
expert still brings the object in from there."""

import numpy as np
import pytest

pytest.importorskip("pybullet")

from sketchify.errors import SketchifyError
from sketchify.sim.record import WIDE_START, RecordConfig, record_episode
from sketchify.sim.scene import sample_scene


def test_wide_start_moves_a_seeded_fraction_of_hands_into_the_box():
    config = RecordConfig(wide_start=0.5)
    moved = 0
    for seed in range(200):
        scene = sample_scene("move_near", seed)
        started = config.start(scene, seed)
        assert started == config.start(scene, seed)  # seeded
        if started.ee_start != scene.ee_start:
            moved += 1
            assert all(lo <= v <= hi for v, (lo, hi) in zip(started.ee_start, WIDE_START, strict=True))
            assert started.placements == scene.placements  # only the hand moves
    assert 70 <= moved <= 130
    assert RecordConfig().start(scene, 0) is scene
    drawer = sample_scene("open_drawer", 0)  # a forward-facing hand keeps the scene's start
    assert RecordConfig(wide_start=1.0).start(drawer, 0) is drawer
    with pytest.raises(SketchifyError, match="wide start"):
        RecordConfig(wide_start=1.5)


def test_expert_succeeds_from_wide_starts(tmp_path):
    config = RecordConfig(image_size=32, wide_start=1.0)
    wins = [record_episode("move_near", seed, None, config, render=False).success for seed in range(4)]
    assert sum(wins) >= 3, wins
    far = [np.linalg.norm(np.subtract(config.start(sample_scene("move_near", s), s).ee_start,
                                      sample_scene("move_near", s).ee_start)) for s in range(4)]
    assert max(far) > 0.05
