"""HL-Gauss targets: a continuous action's target is spread over its neighbouring bins, classes
stay one-hot, sigma 0 is RT-1's cross-entropy exactly, and a policy trained with it still learns."""

import pytest
import torch
import torch.nn.functional as F

from sketchify.policy import Policy, TrainConfig, train
from sketchify.policy.errors import PolicyError
from sketchify.policy.train import smoothed_targets, token_loss

from .conftest import token_accuracy, write_synthetic_shards


def test_smoothed_targets_are_distributions_peaked_at_the_token():
    t = smoothed_targets(torch.tensor([0, 100, 255]), 256, 2.0)
    assert torch.allclose(t.sum(-1), torch.ones(3))
    assert t.argmax(-1).tolist() == [0, 100, 255]
    mid = t[1]
    assert torch.allclose(mid[99], mid[101]) and mid[98] < mid[99] < mid[100]
    assert mid[:90].sum() < 1e-6 and mid[111:].sum() < 1e-6  # ~5 sigma away: nothing
    narrow = smoothed_targets(torch.tensor([7]), 16, 0.05)
    assert torch.allclose(narrow, F.one_hot(torch.tensor([7]), 16).float(), atol=1e-6)


def _logits_tokens():
    torch.manual_seed(0)
    return torch.randn(2, 3, 4, 32), torch.randint(0, 32, (2, 3, 4)), torch.ones(2, 3, dtype=torch.bool)


def test_sigma_zero_and_classes_are_plain_cross_entropy():
    logits, tokens, valid = _logits_tokens()
    plain = F.cross_entropy(logits.reshape(-1, 32), tokens.flatten())
    continuous = torch.tensor([True, True, False, False])
    assert torch.allclose(token_loss(logits, tokens, valid, None, continuous, 0.0)[0], plain)
    # Every dim a class: the smoothing changes nothing.
    assert torch.allclose(token_loss(logits, tokens, valid, None, torch.zeros(4, dtype=torch.bool), 3.0)[0], plain)
    smooth = token_loss(logits, tokens, valid, None, continuous, 3.0)[0]
    assert not torch.allclose(smooth, plain)


def test_a_near_miss_costs_less_than_a_far_one_only_with_smoothing():
    tokens = torch.full((1, 1, 1), 100)
    valid = torch.ones(1, 1, dtype=torch.bool)
    near, far = torch.full((1, 1, 1, 256), -10.0), torch.full((1, 1, 1, 256), -10.0)
    near[..., 101], far[..., 200] = 10.0, 10.0
    cont = torch.tensor([True])
    assert token_loss(near, tokens, valid, None, cont, 2.0)[0] < token_loss(far, tokens, valid, None, cont, 2.0)[0]
    assert torch.allclose(token_loss(near, tokens, valid, None, cont, 0.0)[0],
                          token_loss(far, tokens, valid, None, cont, 0.0)[0])


def test_config_defaults_to_one_hot_and_refuses_negative_sigmas(tmp_path):
    base = dict(shards=("s",), out=str(tmp_path))
    assert TrainConfig(**base, preset="sim").resolved().label_sigma == 0.0
    assert TrainConfig(**base, preset="sim", label_sigma=2.5).resolved().label_sigma == 2.5
    with pytest.raises(PolicyError, match="label_sigma"):
        TrainConfig(**base, label_sigma=-0.5)


def test_policy_trained_with_smoothed_targets_overfits(tmp_path):
    shards = write_synthetic_shards(tmp_path / "shards", episodes=3, per_shard=1, size=32)
    cfg = TrainConfig(shards=(str(shards),), out=str(tmp_path / "run"), preset="tiny", image_size=32,
                      steps=150, batch_size=8, lr=3e-3, shuffle_buffer=64, checkpoint_every=1000,
                      label_sigma=2.0, precision="fp32")  # fp32: the same score on every CPU
    train(cfg)
    policy = Policy.load(tmp_path / "run" / "policy.safetensors")
    assert token_accuracy(policy, shards) > 0.8
