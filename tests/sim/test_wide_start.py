"""Other starts than the scene's: a seeded fraction of episodes starts the hand anywhere over the
counter (wide), low beside the target (near), or with the object already in hand (carry), and
the expert still completes the task from there."""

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


def test_near_start_puts_the_hand_low_beside_the_target_clear_of_the_others():
    from sketchify.sim.catalogue import item
    from sketchify.sim.record import NEAR_START_GAP, NEAR_START_Z

    config = RecordConfig(wide_start=0.25, near_start=0.5)
    kinds = {"wide": 0, "near": 0, "own": 0}
    for seed in range(200):
        scene = sample_scene("move_near", seed)
        started = config.start(scene, seed)
        assert started == config.start(scene, seed)  # seeded
        x, y, z = started.ee_start
        target = scene.placements[scene.target]
        gap = np.hypot(x - target.x, y - target.y) - item(target.name).radius
        if started.ee_start == scene.ee_start:
            kinds["own"] += 1
        elif NEAR_START_Z[0] <= z <= NEAR_START_Z[1]:  # below every wide start (>= 0.22 m)
            kinds["near"] += 1
            assert NEAR_START_GAP[0] - 1e-9 <= gap <= NEAR_START_GAP[1] + 1e-9
            for i, pl in enumerate(scene.placements):
                if i != scene.target:
                    assert np.hypot(x - pl.x, y - pl.y) > item(pl.name).radius + 0.05
        else:
            kinds["wide"] += 1
    assert 25 <= kinds["wide"] <= 75 and 70 <= kinds["near"] <= 130, kinds
    with pytest.raises(SketchifyError, match="near start"):
        RecordConfig(wide_start=0.6, near_start=0.5)


def test_expert_recovers_from_near_starts():
    config = RecordConfig(image_size=32, near_start=1.0)
    wins = [record_episode("move_near", seed, None, config, render=False).success for seed in range(6)]
    assert sum(wins) >= 4, wins


def test_carry_start_records_from_the_object_in_hand_to_its_spot(tmp_path):
    import json

    from mcap_ros2.reader import read_ros2_messages

    config = RecordConfig(image_size=32, carry_start=1.0)
    res = record_episode("move_near", 3, tmp_path, config)
    whole = record_episode("move_near", 3, None, RecordConfig(image_size=32), render=False)
    assert res.success and whole.success
    assert res.steps < whole.steps - 8  # the approach and grasp were not recorded
    states = [json.loads(m.ros_msg.data) for m in read_ros2_messages(res.path, topics=["/object_poses"])]
    assert states[0]["held"] and not states[-1]["held"]
    assert not config.carries(sample_scene("open_drawer", 0), 3)  # move_near only
    segments = RecordConfig(wide_start=0.3, near_start=0.3, carry_start=0.2)
    carried = sum(segments.carries(sample_scene("move_near", s), s) for s in range(200))
    assert 20 <= carried <= 60
    with pytest.raises(SketchifyError, match="carry start"):
        RecordConfig(wide_start=0.5, near_start=0.3, carry_start=0.3)
