"""Action chunking: targets of the next C steps, masked past the episode's end, ensembled at
inference; C = 1 stays RT-1 exactly."""

import numpy as np
import torch

from sketchify.policy import ActionTokenizer, Policy, TrainConfig, train
from sketchify.policy.data import WindowConfig, make_window
from sketchify.policy.train import token_loss

from .conftest import synthetic_sample, token_accuracy, write_synthetic_shards


def _window(chunk: int, t: int):
    sample = synthetic_sample(0, frames=6, size=32)
    tok = ActionTokenizer.fit(sample.actions, ["x", "y", "gripper", "mode"])
    cfg = WindowConfig(goal="sketch", image_size=32, history=3, crop_scale=0.95, chunk=chunk)
    return sample, tok, make_window(sample, t, tok, cfg, np.random.default_rng(0))


def test_window_targets_are_the_next_steps_and_masked_past_the_end():
    sample, tok, item = _window(chunk=3, t=4)  # steps 2, 3, 4 of a 6-step episode
    assert item["tokens"].shape == (3, 3 * 4)
    assert item["future"].tolist() == [[True] * 3, [True, True, True], [True, True, False]]
    # Step 3's chunk: actions 3, 4, 5 in order, chunk major.
    want = tok.tokenize(sample.actions[3:6]).reshape(-1)
    assert item["tokens"][1].tolist() == want.tolist()


def test_window_with_chunk_1_is_rt1s():
    sample, tok, item = _window(chunk=1, t=4)
    assert item["tokens"].tolist() == tok.tokenize(sample.actions[2:5]).tolist()
    assert item["future"].all()


def test_loss_ignores_targets_past_the_end():
    torch.manual_seed(0)
    logits = torch.randn(2, 3, 2 * 4, 16)
    tokens = torch.randint(0, 16, (2, 3, 2 * 4))
    valid = torch.ones(2, 3, dtype=torch.bool)
    future = torch.ones(2, 3, 2, dtype=torch.bool)
    future[:, -1, 1] = False
    loss, _, counted = token_loss(logits, tokens, valid, future)
    assert counted.item() == 2 * 3 * 8 - 2 * 4
    changed = tokens.clone()
    changed[:, -1, 4:] = (changed[:, -1, 4:] + 7) % 16  # only masked targets differ
    assert torch.equal(token_loss(logits, changed, valid, future)[0], loss)


def test_chunked_policy_overfits_and_ensembles(tmp_path):
    shards = write_synthetic_shards(tmp_path / "shards", episodes=3, per_shard=1, size=32)
    cfg = TrainConfig(shards=(str(shards),), out=str(tmp_path / "run"), preset="tiny", image_size=32,
                      steps=150, batch_size=8, lr=3e-3, shuffle_buffer=64, checkpoint_every=1000,
                      history=3, chunk=3, precision="fp32")  # fp32: the same score on every CPU
    train(cfg)
    policy = Policy.load(tmp_path / "run" / "policy.safetensors")
    assert policy.cfg.chunk == 3 and policy.cfg.history == 3
    assert token_accuracy(policy, shards) > 0.9


def test_coordinate_channels_span_the_image():
    from sketchify.policy.network import coordinate_channels

    grid = coordinate_channels(torch.zeros(2, 6, 4, 5))
    assert grid.shape == (2, 2, 4, 5)
    assert grid[0, 0, 0, 0] == -1 and grid[0, 0, 0, -1] == 1  # x grows to the right
    assert grid[0, 1, 0, 0] == -1 and grid[0, 1, -1, 0] == 1  # y grows downwards


def test_sim_preset_builds_with_its_options():
    from sketchify.policy import PolicyNetwork, resolve_config

    cfg = resolve_config("sim", action_dim=11)
    assert (cfg.history, cfg.chunk, cfg.coord_channels, cfg.stem_channels) == (2, 4, True, 8)
    net = PolicyNetwork(cfg)
    frames = torch.zeros(1, 2, 64, 64, 3, dtype=torch.uint8)
    assert net(frames, torch.zeros(1, 64, 64, 3, dtype=torch.uint8)).shape == (1, 2, 4 * 11, 256)


def test_temporal_ensemble_weighs_the_newest_chunk_most():
    from sketchify.policy.inference import temporal_ensemble

    k = 4
    one_hot = torch.eye(k)
    # three chunks of C = 3 steps, 1 dim: each predicted a different token for the current step
    # (the oldest at its step 2, the middle one at its step 1, the newest at its step 0)
    chunks = [one_hot[[0, 0, 1]][:, None], one_hot[[0, 2, 0]][:, None], one_hot[[3, 0, 0]][:, None]]
    even = temporal_ensemble(chunks, 0.0)[0]
    assert torch.allclose(even, torch.tensor([0.0, 1, 1, 1]))  # decay 0: each chunk counts once
    newest = temporal_ensemble(chunks, 50.0)[0]
    assert newest.argmax() == 3 and newest[3] == 1.0
    w = torch.exp(-0.5 * torch.arange(3.0))
    assert torch.allclose(temporal_ensemble(chunks, 0.5)[0], torch.stack([0 * w[0], w[2], w[1], w[0]]))
