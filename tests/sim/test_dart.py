"""DART noise: the executed actions are perturbed, the recorded labels stay the expert's own."""

import numpy as np
import pytest

pytest.importorskip("pybullet")

from sketchify.sim.record import RecordConfig, record_episode
from sketchify.sim.scene import build_world, sample_scene
from sketchify.sim.skills import Perturbation, rollout
from sketchify.sim.world import MAX_DPOS


def test_executor_perturbs_position_only_and_is_seeded():
    action = np.zeros(11, np.float32)
    action[6] = 1.0
    a, b = Perturbation(0.01, 1.0, seed=3).executor(), Perturbation(0.01, 1.0, seed=3).executor()
    outs = [a(action, action) for _ in range(20)]
    assert all(np.array_equal(x, b(action, action)) for x in outs)
    moved = np.stack(outs)
    assert np.abs(moved[:, :3]).max() > 0 and np.abs(moved[:, :3]).max() <= MAX_DPOS
    assert np.array_equal(moved[:, 3:], np.tile(action[3:], (20, 1)))
    # A step that changes the gripper command is executed as the expert asked.
    opening = action.copy()
    opening[6] = -1.0
    assert np.array_equal(a(opening, action), opening)
    assert np.array_equal(Perturbation(0.0).executor()(action, None), action)


def _spied_rollout(perturbation: Perturbation) -> tuple[bool, list, list, list]:
    """The expert on move_near seed 3 under ``perturbation``: (success, labels, the actions
    applied, the finger opening after each)."""
    scene = sample_scene("move_near", 3)
    labels, applied, opening = [], [], []
    world = build_world(scene, 32)
    try:
        original = world.apply

        def spy(action):
            applied.append(np.array(action))
            original(action)
            opening.append(world.finger_opening())

        world.apply = spy
        ok = rollout(scene, world, lambda t, a: labels.append(np.array(a)), perturbation)
    finally:
        world.close()
    return ok, labels, applied, opening


def test_noisy_rollout_labels_are_the_experts_and_it_still_succeeds():
    ok, labels, applied, _ = _spied_rollout(Perturbation(0.01, 0.5, seed=3))
    assert ok
    assert len(applied) == len(labels) - 1  # the terminating step is not applied
    differ = [not np.array_equal(x, y) for x, y in zip(applied, labels, strict=False)]
    assert 0 < sum(differ) < len(differ)


def test_record_config_rejects_bad_noise(tmp_path):
    from sketchify.sim.errors import SimError

    with pytest.raises(SimError, match="noise"):
        RecordConfig(noise_m=0.2)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = record_episode("move_near", 3, tmp_path / "a", RecordConfig(image_size=32, noise_m=0.01))
    record_episode("move_near", 3, tmp_path / "b", RecordConfig(image_size=32, noise_m=0.01))
    assert a.success and (tmp_path / "a" / "move_near-3.mcap").read_bytes() == (tmp_path / "b" / "move_near-3.mcap").read_bytes()


def test_false_close_shuts_the_gripper_on_the_way_in_labelled_open_and_the_expert_recovers():
    from sketchify.sim.errors import SimError

    with pytest.raises(SimError, match="false close"):
        Perturbation(false_close=1.5)
    ok, labels, applied, opening = _spied_rollout(Perturbation(false_close=1.0, false_close_steps=3, seed=3))
    assert ok  # the expert opens again and still does the task
    false = [t for t, (x, y) in enumerate(zip(applied, labels, strict=False)) if x[6] > 0 > y[6]]
    assert len(false) == 3 and false == list(range(false[0], false[0] + 3))
    first_close = next(t for t, y in enumerate(labels) if y[6] > 0)  # the expert's own grasp
    assert false[-1] < first_close
    assert min(opening[t] for t in false) < min(opening[: false[0]])  # the fingers did close
    # Only the gripper is changed: without DART noise the executed moves are the labels.
    assert all(np.array_equal(x[:6], y[:6]) for x, y in zip(applied, labels, strict=False))
