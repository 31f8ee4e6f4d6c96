"""Spatial-softmax keypoints: a token that says where things are, finer than TokenLearner's map."""

import pytest
import torch

from sketchify.policy.config import PolicyConfig, resolve_config
from sketchify.policy.errors import PolicyError
from sketchify.policy.keypoints import KeypointToken
from sketchify.policy.network import PolicyNetwork


def _dots(n: int, side: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Images (N, 1, side, side) of one bright pixel on noise, and its (x, y) in [-1, 1]."""
    images = 0.1 * torch.randn(n, 1, side, side, generator=generator)
    where = torch.randint(0, side, (n, 2), generator=generator)
    images[torch.arange(n), 0, where[:, 1], where[:, 0]] = 1.0
    return images, where.float() / (side - 1) * 2 - 1


def test_keypoint_follows_a_dot_it_learned_to_find():
    torch.manual_seed(0)
    head = KeypointToken(channels=1, keypoints=1, d_model=8)
    g = torch.Generator().manual_seed(0)
    test_images, test_where = _dots(64, 10, g)
    before = (head.points(test_images)[:, 0] - test_where).norm(dim=1).mean().item()
    opt = torch.optim.Adam(head.parameters(), lr=0.03)
    for _ in range(150):
        images, where = _dots(32, 10, g)
        loss = (head.points(images)[:, 0] - where).pow(2).sum(1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = (head.points(test_images)[:, 0] - test_where).norm(dim=1).mean().item()
    # Held-out dots located to within a third of a cell (a cell is 2/9 wide) from ~0.75 at start.
    assert before > 0.5 and after < 0.08, (before, after)


def test_policy_with_keypoints_has_one_more_token_per_frame():
    plain = resolve_config("sim", history=2, image_size=64, action_dim=3)
    with_points = resolve_config("sim", history=2, image_size=64, action_dim=3, keypoints=8)
    assert with_points.frame_tokens == plain.frame_tokens + 1
    net = PolicyNetwork(with_points)
    frames = torch.randint(0, 256, (2, 2, 64, 64, 3), dtype=torch.uint8)
    goal = torch.randint(0, 256, (2, 64, 64, 3), dtype=torch.uint8)
    assert net.encode(frames, goal).shape == (2, 2, with_points.frame_tokens, with_points.d_model)
    assert net(frames, goal).shape == (2, 2, 4 * 3, with_points.action_bins)
    # An older checkpoint's config (no key) has none; a negative count is refused.
    assert PolicyConfig.from_dict({"goal": "sketch"}).keypoints == 0
    with pytest.raises(PolicyError, match="keypoints = -2"):
        PolicyConfig(keypoints=-2)


def test_train_policy_refuses_a_negative_keypoint_count_other_than_the_presets(tmp_path, capsys):
    from sketchify.cli import main

    # -1 means "the preset's"; -2 used to train silently as -1.
    code = main(["train-policy", "--shards", str(tmp_path), "--out", str(tmp_path / "run"), "--keypoints", "-2"])
    assert code != 0
    assert "keypoints = -2" in capsys.readouterr().err


def test_keypoints_at_stride_4_see_a_map_twice_as_fine_with_the_stride_8_map_beside_it():
    coarse = PolicyNetwork(resolve_config("sim", history=1, image_size=64, action_dim=3, keypoints=4))
    fine_cfg = resolve_config("sim", history=1, image_size=64, action_dim=3, keypoints=4, keypoint_stride=4)
    fine = PolicyNetwork(fine_cfg)
    x = torch.randn(2, fine.efficientnet.stem[0].in_channels, 64, 64)
    _, tap8 = coarse.efficientnet.forward_tap(x)
    _, tap4 = fine.efficientnet.forward_tap(x)
    assert tap8.shape[-2:] == (8, 8) and tap4.shape[-2:] == (16, 16)
    # the stride-4 block's channels, then the stride-8 block's upsampled
    assert tap4.shape[1] == fine.efficientnet.tap_channels > tap8.shape[1] == coarse.efficientnet.tap_channels
    frames = torch.randint(0, 256, (2, 1, 64, 64, 3), dtype=torch.uint8)
    goal = torch.randint(0, 256, (2, 64, 64, 3), dtype=torch.uint8)
    assert fine(frames, goal).shape == (2, 1, 4 * 3, fine_cfg.action_bins)
    # the key round-trips, older checkpoints (no key) keep stride 8, other strides are refused
    assert PolicyConfig.from_dict(fine_cfg.to_dict()) == fine_cfg
    assert PolicyConfig.from_dict({"goal": "sketch"}).keypoint_stride == 8
    with pytest.raises(PolicyError, match="keypoint_stride = 2"):
        PolicyConfig(keypoint_stride=2)
