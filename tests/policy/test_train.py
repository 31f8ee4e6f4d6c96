import itertools
import json

import cv2
import numpy as np
import pytest
import torch

from sketchify.cli import main
from sketchify.policy import (
    ActionTokenizer,
    Policy,
    PolicyNetwork,
    TrainConfig,
    resolve_config,
    train,
)
from sketchify.policy.checkpoint import load_policy_checkpoint, save_policy
from sketchify.policy.errors import PolicyError
from sketchify.policy.train import learning_rate
from sketchify.shards import open_shards

from .conftest import token_accuracy, write_synthetic_shards


def _rows(path):
    return [row for row in map(json.loads, path.read_text().splitlines()) if "step" in row]


def test_tiny_policy_overfits_a_handful_of_episodes(tmp_path):
    shards = write_synthetic_shards(tmp_path / "shards", episodes=3, per_shard=1, size=32)
    cfg = TrainConfig(shards=(str(shards),), out=str(tmp_path / "run"), preset="tiny", image_size=32,
                      steps=150, batch_size=8, lr=3e-3, shuffle_buffer=64, checkpoint_every=1000,
                      precision="fp32")  # fp32: the same score on every CPU
    result = train(cfg)
    assert result.rows[0]["loss"] > 5.0  # ln(256) = 5.5: chance at the start
    policy = Policy.load(tmp_path / "run" / "policy.safetensors")
    # Every step of every episode, in eval mode with the centred crop, as a robot would run it.
    assert token_accuracy(policy, shards) > 0.9


def _small_run(tmp_path, name, steps=8, **kw):
    shards = tmp_path / "shards"
    if not shards.exists():
        write_synthetic_shards(shards, episodes=3, per_shard=1, size=32)
    return TrainConfig(shards=(str(shards),), out=str(tmp_path / name), image_size=32, steps=steps,
                       batch_size=4, lr=3e-3, shuffle_buffer=16, checkpoint_every=4, **kw)


def test_resume_continues_the_same_run(tmp_path):
    train(_small_run(tmp_path, "straight"))

    class Crash(Exception):
        pass

    def crash_at_6(step, _row):
        if step == 6:  # after the checkpoint at 4, with rows 5 and 6 logged
            raise Crash

    with pytest.raises(Crash):
        train(_small_run(tmp_path, "resumed"), on_step=crash_at_6)
    assert load_policy_checkpoint(tmp_path / "resumed" / "policy.safetensors").step == 4
    train(_small_run(tmp_path, "resumed"), resume=True)

    keys = ("step", "loss", "accuracy", "lr")
    straight = [{k: r[k] for k in keys} for r in _rows(tmp_path / "straight" / "metrics.jsonl")]
    resumed = [{k: r[k] for k in keys} for r in _rows(tmp_path / "resumed" / "metrics.jsonl")]
    assert [r["step"] for r in resumed] == list(range(1, 9))
    assert resumed == straight
    a = load_policy_checkpoint(tmp_path / "straight" / "policy.safetensors").state_dict
    b = load_policy_checkpoint(tmp_path / "resumed" / "policy.safetensors").state_dict
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_weight_average_is_served_and_resume_replays_it(tmp_path):
    """--ema: policy.safetensors holds the moving average (what eval runs), policy-raw the
    weights trained; a run killed after its checkpoint and resumed ends with the same bytes in both."""
    train(_small_run(tmp_path, "straight", ema=0.9, shift_px=2))

    class Crash(Exception):
        pass

    def crash_at_6(step, _row):
        if step == 6:
            raise Crash

    with pytest.raises(Crash):
        train(_small_run(tmp_path, "resumed", ema=0.9, shift_px=2), on_step=crash_at_6)
    train(_small_run(tmp_path, "resumed", ema=0.9, shift_px=2), resume=True)
    for name in ("policy.safetensors", "policy-raw.safetensors"):
        a = load_policy_checkpoint(tmp_path / "straight" / name).state_dict
        b = load_policy_checkpoint(tmp_path / "resumed" / name).state_dict
        assert all(torch.equal(a[k], b[k]) for k in a), name
    served = load_policy_checkpoint(tmp_path / "straight" / "policy.safetensors").state_dict
    raw = load_policy_checkpoint(tmp_path / "straight" / "policy-raw.safetensors").state_dict
    assert any(not torch.equal(served[k], raw[k]) for k in served if served[k].is_floating_point())
    with pytest.raises(PolicyError, match="ema"):
        TrainConfig(shards=("x",), out="y", ema=1.0)


def test_save_load_gives_identical_outputs_and_act_matches_the_window(tmp_path):
    torch.manual_seed(0)
    cfg = resolve_config("tiny", image_size=32, action_dim=3)
    net = PolicyNetwork(cfg)
    frames = torch.randint(0, 256, (2, 6, 32, 32, 3), dtype=torch.uint8)
    goal = torch.randint(0, 256, (2, 32, 32, 3), dtype=torch.uint8)
    with torch.no_grad():
        net(frames, goal)  # non-trivial BatchNorm statistics, saved as buffers
    net.eval()
    tok = ActionTokenizer.fit(np.array([[0, -1, 0], [1, 1, 1]], np.float32), ["x", "y", "mode"])
    save_policy(tmp_path / "p.safetensors", net, cfg, tok, {"note": "test"}, step=7)
    policy = Policy.load(tmp_path / "p.safetensors")
    assert policy.info["step"] == 7 and policy.action_tokenizer == tok
    with torch.no_grad():
        assert torch.equal(net(frames, goal), policy.network(frames, goal))

    # act() with its cached history = the full-window forward on the padded history.
    rng = np.random.default_rng(0)
    obs = [rng.integers(0, 256, (40, 40, 3), dtype=np.uint8) for _ in range(8)]
    goal_img = rng.integers(0, 256, (40, 40, 3), dtype=np.uint8)
    policy.reset(goal_img)
    actions = [policy.act(o) for o in obs]
    again = Policy.load(tmp_path / "p.safetensors")
    again.reset(goal_img)
    assert all(np.array_equal(a, again.act(o)) for a, o in zip(actions, obs, strict=True))
    prep = lambda im: policy._image(im, "x")[0]  # noqa: E731
    window = torch.stack([prep(obs[max(i, 0)]) for i in range(7 - 5, 8)])[None]  # steps 2..7
    with torch.no_grad():
        expected = policy.network(window, prep(goal_img)[None])[0, -1].argmax(-1).numpy()
    assert np.array_equal(actions[-1], tok.detokenize(expected))
    assert actions[-1].dtype == np.float32 and actions[-1].shape == (3,)
    with pytest.raises(PolicyError, match="needs an image"):
        policy.reset("push the block")
    grey = goal_img[:, :, 0]  # the translator's (H, W) sketches are taken as they are
    policy.reset(grey)
    first = policy.act(obs[0])
    policy.reset(np.repeat(grey[:, :, None], 3, axis=2))
    assert np.array_equal(first, policy.act(obs[0]))


def test_cli_tiny_run_lowers_the_loss_and_writes_a_checkpoint(tmp_path, capsys):
    shards = write_synthetic_shards(tmp_path / "shards", episodes=4, per_shard=2)
    out = tmp_path / "run"
    code = main(["train-policy", "--shards", str(shards), "--out", str(out), "--preset", "tiny",
                 "--steps", "60", "--batch-size", "4", "--checkpoint-every", "30"])
    assert code == 0
    assert "trained to step 60" in capsys.readouterr().out
    lines = (out / "metrics.jsonl").read_text().splitlines()
    header = json.loads(lines[0])
    assert header["config"]["preset"] == "tiny" and header["policy"]["image_size"] == 64
    rows = _rows(out / "metrics.jsonl")
    assert len(rows) == 60 and {"loss", "accuracy", "lr", "steps_per_s", "samples_per_s"} <= set(rows[0])
    fifth = len(rows) // 5
    first = np.mean([r["loss"] for r in rows[:fifth]])
    last = np.mean([r["loss"] for r in rows[-fifth:]])
    assert last < 0.8 * first
    ckpt = load_policy_checkpoint(out / "policy.safetensors")
    assert ckpt.step == 60 and ckpt.policy_config.goal == "sketch" and ckpt.action_tokenizer.dim == 4
    # The shards' frames are 48 x 48 (the policy sees 64): eval renders at 48 unless told otherwise.
    assert ckpt.data["frame_size"] == [48, 48] and ckpt.data["view"] == list(ckpt.policy_config.view)
    assert (out / "checkpoints" / "step-000030.safetensors").exists()
    curve = cv2.imread(str(out / "loss.png"))
    assert curve is not None and curve.shape[2] == 3 and (curve < 250).any()


def test_cli_errors(tmp_path, capsys):
    assert main(["train-policy", "--out", str(tmp_path / "x")]) == 2
    assert "--shards DIR... is required" in capsys.readouterr().err
    assert main(["train-policy", "--shards", str(tmp_path / "none"), "--out", str(tmp_path / "x")]) == 1
    err = capsys.readouterr().err
    assert "no such shard directory" in err and len(err.strip().splitlines()) == 1
    assert main(["train-policy", "--out", str(tmp_path / "x"), "--resume"]) == 1
    assert "no such checkpoint" in capsys.readouterr().err


def test_learning_rate_warms_up_then_decays():
    cfg = TrainConfig(shards=("x",), out="y", steps=100, lr=1e-3, warmup_steps=10).resolved()
    lrs = [learning_rate(s, cfg) for s in range(100)]
    assert lrs[0] == pytest.approx(1e-4) and lrs[9] == pytest.approx(1e-3)
    assert all(a >= b for a, b in itertools.pairwise(lrs[9:])) and lrs[-1] > 1e-4 * 0.99


@pytest.mark.parametrize("goal", ["image", "language"])
def test_other_goal_modalities_train_and_act(tmp_path, goal):
    cfg = _small_run(tmp_path, f"run_{goal}", steps=3, goal=goal)
    rows = train(cfg).rows
    assert len(rows) == 3 and np.isfinite([r["loss"] for r in rows]).all()
    policy = Policy.load(tmp_path / f"run_{goal}" / "policy.safetensors")
    assert policy.goal_modality == goal
    sample = next(iter(open_shards(tmp_path / "shards")))
    policy.reset(sample.meta["instruction"] if goal == "language" else sample.goal_rgb())
    action = policy.act(sample.frame_rgb(0))
    assert action.shape == (4,) and float(action[3]).is_integer()  # the mode dim is a class
