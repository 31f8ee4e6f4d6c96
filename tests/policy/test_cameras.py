"""Policies of several cameras (issue 30, item 4): ``train-policy --cameras`` on shards that
relabel wrote from a two-camera recording, the checkpoint's record of the cameras, ``Policy``
fed a dict of frames, and eval refusing what it cannot feed.

The recording (a real ROS 1 bag, RecordingWriter) is built so that only the second camera
tells what to do. Every episode's front camera, the goal camera, shows the same pictures (a block
stepping across the table with the step number, the same in every episode), so its goal image is
the same in every episode too (``goal.jpg``; A distorts each ``sketch.png`` its own way). The wrist camera shows a white square in its left or right half,
at a height of its own per episode, and the action ``x`` is -1 for left and +1 for right.
A policy of the front camera alone sees identical inputs in a left and a right episode: it is
blind to ``x`` by construction, and held-out it scores exactly chance.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from sketchify.cli import main
from sketchify.episodes.writer import RecordingWriter, header
from sketchify.policy import Policy, PolicyError
from sketchify.policy.checkpoint import load_policy_checkpoint
from sketchify.policy.config import PolicyConfig
from sketchify.shards import open_shards

FRONT_TOPIC, WRIST_TOPIC = "/camera/image/compressed", "/wrist/image/compressed"
FRONT, WRIST = "camera_image_compressed", "wrist_image_compressed"  # their camera names
FRAMES, SIZE, PERIOD_NS = 4, 40, 100_000_000
START_NS = 1_700_000_000_000_000_000
PIPELINE = f"""[source]
image_topics = ["{FRONT_TOPIC}", "{WRIST_TOPIC}"]
[actions]
topic = "/action"
max_skew_ms = 20
[episodes]
split = "gap"
"""
TRAIN = ["--preset", "tiny", "--image-size", "32", "--history", "2", "--batch-size", "8",
         "--lr", "3e-3", "--precision", "fp32", "--log-every", "10"]


def _jpeg(rgb: np.ndarray) -> bytes:
    return cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()


def front_frame(t: int) -> np.ndarray:
    """The goal camera at step t: the same in every episode."""
    img = np.full((SIZE, SIZE, 3), (120, 110, 100), np.uint8)
    x = 6 + t * 8
    cv2.rectangle(img, (x, 26), (x + 8, 34), (200, 60, 40), -1)
    return img


def wrist_frame(right: bool, height: int) -> np.ndarray:
    """The second camera: a white square in its left or right half."""
    img = np.full((SIZE, SIZE, 3), 30, np.uint8)
    x = 26 if right else 4
    cv2.rectangle(img, (x, height), (x + 10, height + 10), (255, 255, 255), -1)
    return img


def write_two_camera_bag(path: Path, episodes: int, seed: int) -> Path:
    """``episodes`` episodes (left, right, left, ...) 5 s apart in one bag: both cameras and an
    action (x, mode) per step; mode is 1 on the last step (terminate)."""
    rng = np.random.default_rng(seed)
    layout = {"dim": [{"label": a, "size": 1, "stride": 1} for a in ("x", "mode")]}
    with RecordingWriter(path, "ros1") as w:
        for e in range(episodes):
            right, height = e % 2 == 1, int(rng.integers(2, SIZE - 12))
            for t in range(FRAMES):
                ns = START_NS + e * 5_000_000_000 + t * PERIOD_NS
                for topic, rgb in ((FRONT_TOPIC, front_frame(t)), (WRIST_TOPIC, wrist_frame(right, height))):
                    w.write(topic, "sensor_msgs/msg/CompressedImage", ns,
                            {"header": header(ns, "cam"), "format": "jpeg", "data": _jpeg(rgb)})
                w.write("/action", "std_msgs/msg/Float32MultiArray", ns + 1_000_000,
                        {"layout": layout, "data": [1.0 if right else -1.0, float(t == FRAMES - 1)]})
    return path


def relabel(root: Path, name: str, episodes: int, seed: int) -> Path:
    (root / name).mkdir(parents=True)
    write_two_camera_bag(root / name / "rec.bag", episodes, seed)
    toml = root / "two_cameras.toml"
    toml.write_text(PIPELINE)
    out = root / f"{name}-shards"
    args = ["relabel", str(root / name), str(out), "--goal-mix", "image=1", "--workers", "1", "--pipeline", str(toml)]
    assert main(args) == 0
    return out


@pytest.fixture(scope="module")
def two_camera_shards(tmp_path_factory) -> dict[str, Path]:
    """Relabel's shards of a training bag (32 episodes) and a held-out one (16, other heights)."""
    root = tmp_path_factory.mktemp("two-cameras")
    return {"train": relabel(root, "train", 32, seed=1), "held_out": relabel(root, "held_out", 16, seed=2)}


def train_cli(shards: Path, out: Path, steps: int, *extra: str) -> Path:
    args = ["train-policy", "--shards", str(shards), "--out", str(out), "--steps", str(steps),
            "--checkpoint-every", str(steps), *TRAIN, *extra]
    assert main(args) == 0
    return out


def direction_accuracy(policy: Policy, shards: Path) -> float:
    """Fraction of held-out steps where the sign of the policy's x is the recorded one's, the
    frames fed as the policy takes them: a dict of its cameras' frames, or the goal camera's."""
    cameras = policy.info["cameras"]
    hits = total = 0
    for sample in open_shards(shards):
        policy.reset(sample.goal_rgb() if policy.goal_modality == "image" else sample.sketch_rgb())
        for t in range(len(sample)):
            frame = {c: sample.camera_frame_rgb(c, t) for c in cameras} if cameras else sample.frame_rgb(t)
            hits += int(np.sign(policy.act(frame)[0]) == np.sign(sample.actions[t, 0]))
            total += 1
    return hits / total


def final_loss(out: Path) -> float:
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()[1:]]
    return float(np.mean([r["loss"] for r in rows[-3:]]))


def test_relabel_writes_both_cameras_of_the_bag(two_camera_shards):
    samples = list(open_shards(two_camera_shards["train"]))
    assert len(samples) == 32 and all(s.cameras == (FRONT, WRIST) and s.goal_camera == FRONT for s in samples)
    assert all(s.goal == samples[0].goal for s in samples)  # the goal tells no episode from another
    assert {float(s.actions[0, 0]) for s in samples} == {-1.0, 1.0}


def test_a_policy_of_both_cameras_learns_what_only_the_second_shows(two_camera_shards, tmp_path):
    """Trained on both cameras, the policy gets x right on held-out episodes; the same run on
    the goal camera alone (the default) cannot tell left from right: exactly chance held out,
    and a training loss that stays well above the two-camera policy's."""
    # Image goals: goal.jpg is the same in every episode (A's distortions make each sketch its own).
    both = train_cli(two_camera_shards["train"], tmp_path / "both", 80, "--goal", "image", "--cameras", "all")
    one = train_cli(two_camera_shards["train"], tmp_path / "one", 80, "--goal", "image")
    policy = Policy.load(both / "policy.safetensors")
    assert policy.info["cameras"] == [FRONT, WRIST]
    assert direction_accuracy(policy, two_camera_shards["held_out"]) >= 0.85
    blind = Policy.load(one / "policy.safetensors")
    assert blind.info["cameras"] == [] and blind.cfg.cameras == ()
    assert direction_accuracy(blind, two_camera_shards["held_out"]) == 0.5
    assert final_loss(both) < 0.5 * final_loss(one), (final_loss(both), final_loss(one))


def test_offline_eval_feeds_every_camera(two_camera_shards, tmp_path):
    from sketchify.eval.offline import evaluate_offline

    out = train_cli(two_camera_shards["train"], tmp_path / "both", 4, "--cameras", f"{WRIST},{FRONT}")
    metrics = evaluate_offline(out / "policy.safetensors", [two_camera_shards["held_out"]], max_episodes=3)
    assert [r["error"] for r in metrics["episodes"]] == [None, None, None]


def test_the_checkpoint_records_the_cameras(two_camera_shards, tmp_path):
    out = train_cli(two_camera_shards["train"], tmp_path / "run", 2, "--cameras", f"{WRIST},{FRONT}")
    ckpt = load_policy_checkpoint(out / "policy.safetensors")
    assert ckpt.policy_config.cameras == (FRONT, WRIST)  # the goal camera first
    assert ckpt.train_config["cameras"] == [FRONT, WRIST]
    assert ckpt.data["cameras"] == {FRONT: [SIZE, SIZE], WRIST: [SIZE, SIZE]}
    assert "camera_embedding" in ckpt.state_dict and ckpt.state_dict["camera_embedding"].shape == (2, 1, 64)
    policy = Policy.load(out / "policy.safetensors")
    policy.reset(np.zeros((SIZE, SIZE, 3), np.uint8))
    with pytest.raises(PolicyError, match=f"this policy sees cameras {FRONT}, {WRIST}: act.* takes a dict"):
        policy.act(front_frame(0))
    with pytest.raises(PolicyError, match=r"got \['camera_image_compressed'\]"):
        policy.act({FRONT: front_frame(0)})
    action = policy.act({FRONT: front_frame(0), WRIST: wrist_frame(True, 5)})
    assert action.shape == (2,)


def test_a_run_of_two_cameras_resumes_bit_for_bit(two_camera_shards, tmp_path):
    """Stopped after its checkpoint at step 2 and resumed, a two-camera run ends with the
    uninterrupted run's weights: the cameras come back from the checkpoint, not the flags."""
    import torch

    from sketchify.policy import TrainConfig, train

    def run(name: str, cameras: tuple[str, ...]) -> TrainConfig:
        return TrainConfig(shards=(str(two_camera_shards["train"]),), out=str(tmp_path / name), image_size=32,
                           history=2, steps=4, batch_size=4, lr=3e-3, shuffle_buffer=16, checkpoint_every=2,
                           precision="fp32", cameras=cameras)

    class Stop(Exception):
        pass

    def stop_at_3(step: int, _row: object) -> None:
        if step == 3:  # after the checkpoint at 2
            raise Stop

    train(run("straight", ("all",)))
    with pytest.raises(Stop):
        train(run("resumed", ("all",)), on_step=stop_at_3)
    train(run("resumed", ()), resume=True)
    a = load_policy_checkpoint(tmp_path / "straight" / "policy.safetensors")
    b = load_policy_checkpoint(tmp_path / "resumed" / "policy.safetensors")
    assert b.step == 4 and b.policy_config.cameras == (FRONT, WRIST)
    assert all(torch.equal(a.state_dict[k], b.state_dict[k]) for k in a.state_dict)


def _run_bytes(shards: Path, out: Path, *extra: str) -> dict[str, str]:
    """sha256 of each file a 2-step run writes into ``out`` (removed first: the path is part of
    the stored config); ``loss.png`` aside (matplotlib's own bytes)."""
    import shutil

    shutil.rmtree(out, ignore_errors=True)
    train_cli(shards, out, 2, *extra)
    files = ["policy.safetensors", "optimizer.safetensors", "checkpoints/step-000002.safetensors"]
    return {f: hashlib.sha256((out / f).read_bytes()).hexdigest() for f in files} | {
        "metrics": json.dumps(json.loads((out / "metrics.jsonl").read_text().splitlines()[0]))}


def test_the_goal_camera_alone_is_the_default_run_byte_for_byte(two_camera_shards, tmp_path, shards_dir):
    """``--cameras`` naming the goal camera, or ``all`` of one-camera shards, is the run without
    it: the same checkpoint bytes, and no ``cameras`` key in its configs or data record."""
    default = _run_bytes(two_camera_shards["train"], tmp_path / "run")
    assert _run_bytes(two_camera_shards["train"], tmp_path / "run", "--cameras", FRONT) == default
    ckpt = load_policy_checkpoint(tmp_path / "run" / "policy.safetensors")
    assert "cameras" not in ckpt.train_config and "cameras" not in ckpt.data
    assert "cameras" not in ckpt.policy_config.to_dict()
    one_camera = _run_bytes(shards_dir, tmp_path / "one")
    assert _run_bytes(shards_dir, tmp_path / "one", "--cameras", "all") == one_camera


def test_a_shard_without_a_requested_camera_is_refused_in_one_line(shards_dir, tmp_path, capsys):
    """One-camera shards (tests/policy/conftest.py, topic /camera): asking for a wrist camera
    names the shard file, the sample and what it has."""
    assert main(["train-policy", "--shards", str(shards_dir), "--out", str(tmp_path / "run"), "--steps", "1",
                 *TRAIN, "--cameras", "camera,wrist"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert f"{shards_dir / 'shard-000000.tar'}: sample 'ep_000' has no camera wrist (its cameras: camera)" in err
    assert not (tmp_path / "run" / "policy.safetensors").exists()


def test_cameras_without_the_goal_camera_are_refused(two_camera_shards, tmp_path, capsys):
    assert main(["train-policy", "--shards", str(two_camera_shards["train"]), "--out", str(tmp_path / "run"),
                 "--steps", "1", *TRAIN, "--cameras", WRIST]) == 1
    assert f"--cameras {WRIST}: must include the goal camera {FRONT}" in capsys.readouterr().err


def test_the_simulator_eval_refuses_a_policy_of_several_cameras(two_camera_shards, tmp_path):
    from sketchify.eval.agents import load_checkpoint_policy
    from sketchify.eval.errors import EvalError

    out = train_cli(two_camera_shards["train"], tmp_path / "run", 1, "--cameras", "all")
    with pytest.raises(EvalError, match=f"the policy sees cameras {FRONT}, {WRIST}, and the simulator renders one camera"):
        load_checkpoint_policy(str(out / "policy.safetensors"), threads=1)


def test_other_cameras_are_seen_whole_and_the_view_cuts_the_goal_camera(two_camera_shards):
    """``view`` is a square of the goal camera's picture; RT-1's crop of another camera is taken
    in its whole image."""
    from sketchify.policy.action_tokenizer import ActionTokenizer
    from sketchify.policy.data import WindowConfig, make_window
    from sketchify.policy.preprocess import crop_resize

    sample = next(open_shards(two_camera_shards["train"]))
    tok = ActionTokenizer.fit(sample.actions, ("x", "mode"), bins=16)
    view = (0.25, 0.25, 0.5)
    cfg = WindowConfig(goal="sketch", image_size=32, history=2, crop_scale=1.0, view=view, random_crop=False,
                       cameras=(FRONT, WRIST))
    item = make_window(sample, 1, tok, cfg, np.random.default_rng(0))
    assert item["frames"].shape == (2, 2, 32, 32, 3)  # (D, K, S, S, 3)
    for t in (0, 1):
        np.testing.assert_array_equal(item["frames"][t, 0], crop_resize(sample.camera_frame_rgb(FRONT, t), view, 32))
        np.testing.assert_array_equal(item["frames"][t, 1], crop_resize(sample.camera_frame_rgb(WRIST, t), (0, 0, 1), 32))


def test_configs_of_one_camera_and_their_checks():
    old = PolicyConfig(action_dim=2).to_dict()
    assert "cameras" not in old and PolicyConfig.from_dict(old).cameras == ()  # older checkpoints
    cfg = PolicyConfig(action_dim=2, cameras=["front", "wrist"])
    assert cfg.cameras == ("front", "wrist") and PolicyConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.frame_tokens == 2 * PolicyConfig(action_dim=2).frame_tokens
    with pytest.raises(PolicyError, match="one camera is"):
        PolicyConfig(cameras=("front",))
    with pytest.raises(PolicyError, match="distinct camera names"):
        PolicyConfig(cameras=("front", "front"))
    with pytest.raises(PolicyError, match='"all" stands alone'):
        from sketchify.policy import TrainConfig

        TrainConfig(shards=(), out="x", cameras=("all", "front"))


def test_each_camera_is_tokenised_as_one_camera_plus_its_embedding():
    """The tokens of a step of two cameras (with keypoints and a state) are a one-camera network's
    tokens of each camera's frame, each plus its camera's embedding, then the state token."""
    import torch

    from sketchify.policy.config import resolve_config
    from sketchify.policy.network import PolicyNetwork

    one_cfg = resolve_config("tiny", image_size=32, history=2, action_dim=2, keypoints=2,
                             state_mean=(0.0,), state_std=(1.0,))
    torch.manual_seed(0)
    one = PolicyNetwork(one_cfg).eval()
    two = PolicyNetwork(PolicyConfig.from_dict({**one_cfg.to_dict(), "cameras": [FRONT, WRIST]})).eval()
    shared = {k: v for k, v in one.state_dict().items() if not k.startswith("transformer.position")}
    assert two.load_state_dict(shared, strict=False).missing_keys == ["camera_embedding", "transformer.position"]
    rng = np.random.default_rng(0)
    frames = torch.from_numpy(rng.integers(0, 256, (1, 2, 2, 32, 32, 3), dtype=np.uint8))  # (B, D, K, H, W, 3)
    goal = torch.from_numpy(rng.integers(0, 256, (1, 32, 32, 3), dtype=np.uint8))
    state = torch.zeros(1, 2, 1)
    with torch.no_grad():
        tokens = two.encode(frames, goal, state=state)  # (B, D, 2 * (8 + 1) + 1, d_model)
        per_camera = [one.encode(frames[:, :, k], goal, state=state) for k in range(2)]
    s = one_cfg.camera_tokens
    assert tokens.shape == (1, 2, 2 * s + 1, 64) == (1, 2, two.cfg.frame_tokens, 64)
    for k in range(2):
        expected = per_camera[k][:, :, :s] + two.camera_embedding[k]
        torch.testing.assert_close(tokens[:, :, k * s:(k + 1) * s], expected, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(tokens[:, :, -1], per_camera[0][:, :, -1])  # the state's, once per step
    with pytest.raises(PolicyError, match=r"frames must be \(B, D, 2, H, W, 3\)"):
        two.encode(frames[:, :, 0], goal, state=state)
