"""Proprioception (``--state``): the shards' state vectors reach the policy as one token per
frame, standardised with the training data's statistics stored in the checkpoint."""

import dataclasses

import numpy as np
import pytest

from sketchify.policy import Policy, PolicyError, TrainConfig, train
from sketchify.policy.data import state_statistics

from .conftest import synthetic_sample, write_relabel_output, write_synthetic_shards


def _state_driven_sample(index: int, frames: int = 8, size: int = 32):
    """Every frame of every episode looks the same; the x action is the sign of the first state
    value, so only a policy that reads the state can get it right."""
    base = synthetic_sample(0, frames, size)
    rng = np.random.default_rng(index)
    state = rng.normal(0.3, 2.0, (frames, 3)).astype(np.float32)  # offset and scale to standardise
    actions = base.actions.copy()
    actions[:, 0] = np.where(state[:, 0] > 0.3, 1.0, -1.0)
    obs = tuple([base.obs[0]] * frames)
    return dataclasses.replace(base, key=f"ep_{index:03d}", obs=obs, actions=actions, state=state,
                               meta={**base.meta, "id": f"ep_{index:03d}", "state_names": ["a", "b", "c"]})


def _train(tmp_path, shards, state: bool):
    out = tmp_path / ("with" if state else "without")
    cfg = TrainConfig(shards=(str(shards),), out=str(out), preset="tiny", image_size=32, steps=120,
                      batch_size=16, lr=3e-3, shuffle_buffer=64, checkpoint_every=1000, history=1,
                      state=state, precision="fp32")  # fp32: the same score on every CPU
    train(cfg)
    return Policy.load(out / "policy.safetensors")


def _x_accuracy(policy, samples) -> float:
    hits = total = 0
    for sample in samples:
        policy.reset(sample.sketch_rgb())
        for t in range(len(sample)):
            state = sample.state[t] if policy.cfg.state_dim else None
            action = policy.act(sample.frame_rgb(t), state) if state is not None else policy.act(sample.frame_rgb(t))
            hits += int(np.sign(action[0]) == np.sign(sample.actions[t, 0]))
            total += 1
    return hits / total


def test_a_policy_with_state_learns_what_only_the_state_tells(tmp_path):
    samples = [_state_driven_sample(i) for i in range(6)]
    shards = write_relabel_output(tmp_path / "shards", samples, per_shard=3)
    with_state = _train(tmp_path, shards, state=True)
    without = _train(tmp_path, shards, state=False)
    assert with_state.cfg.state_dim == 3 and without.cfg.state_dim == 0
    # The stored statistics are the data's, and survive the checkpoint as the config's tuples.
    data = np.concatenate([s.state for s in samples]).astype(np.float64)
    np.testing.assert_allclose(with_state.cfg.state_mean, data.mean(0), rtol=1e-6)
    np.testing.assert_allclose(with_state.cfg.state_std, data.std(0), rtol=1e-6)
    assert _x_accuracy(with_state, samples) >= 0.9
    # Without the state every input is the same frame and sketch, so the policy acts the same at
    # every step and scores the share of steps with its sign: at most max(p, 1 - p) = 0.54 of
    # these seeded episodes' steps on any CPU, below the bound.
    assert _x_accuracy(without, samples) <= 0.75


def test_a_state_policy_refuses_to_act_without_the_state(tmp_path):
    samples = [_state_driven_sample(i, frames=4) for i in range(2)]
    shards = write_relabel_output(tmp_path / "shards", samples, per_shard=2)
    out = tmp_path / "run"
    train(TrainConfig(shards=(str(shards),), out=str(out), preset="tiny", image_size=32, steps=2,
                      batch_size=2, checkpoint_every=1000, history=1, state=True))
    policy = Policy.load(out / "policy.safetensors")
    policy.reset(samples[0].sketch_rgb())
    with pytest.raises(PolicyError, match="state"):
        policy.act(samples[0].frame_rgb(0))
    assert policy.act(samples[0].frame_rgb(0), samples[0].state[0]).shape == (4,)


def test_state_statistics_need_state_in_every_sample(tmp_path):
    shards = write_synthetic_shards(tmp_path / "shards", episodes=2, per_shard=2)  # no state.npy
    with pytest.raises(PolicyError, match=r"no state\.npy"):
        state_statistics(sorted(shards.glob("*.tar")))
