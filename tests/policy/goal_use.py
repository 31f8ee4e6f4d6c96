"""The goal-use setup (issue 9, item 12): the same first observation, two goals, two actions.

A scene holds two blocks, a red one in the left third of the table and a blue one in the right
third, at random heights, and a gripper (a dark disc) at the centre. The episode is "move toward
the <target> block": the gripper moves at a constant speed toward the target's side, so the
action's x component (``x``) is negative for the left block and positive for the right one. Every
scene is written twice, once per target, and both episodes start from the *same* frame: at step 0
only the goal tells the two apart. The goal sketch is a line drawing of the final frame (both
blocks' outlines, the gripper scribbled in where it ended), the goal image that frame itself, the
instruction names the target's colour.

``write_goal_use_shards`` writes them with the project's shard writer and manifest (as relabel
does); ``constant_goal=True`` gives every episode the same blank sketch, goal image and
instruction: the goal-blind control trains on those and is tested on them, so it is blind by
construction (the same network, observations and actions, a goal input that never varies).
Trained on each episode's goal swapped for another's instead (goals that say nothing), a control
still reacts to real goals through weights that noise set, and that noise follows the CPU's
floating point: 0.70 of held-out cases on an AVX2 EPYC, against a bound of 0.65 (issue 28).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from sketchify.shards import ShardSample

from .conftest import write_relabel_output

ACTION_NAMES = ["x", "y", "gripper", "mode"]
TARGETS = ("left", "right")
COLOURS = {"left": (220, 40, 40), "right": (40, 70, 230)}  # red, blue (RGB)
COLOUR_WORDS = {"left": "red", "right": "blue"}
FRAMES = 5
SIZE = 64
HALF = 5  # block half side (px)
GRIPPER_R = 4
SPEED = 0.05  # table units (image widths) per step


@dataclass(frozen=True)
class GoalUseScene:
    """Block centres (px) of one scene; the gripper starts at the image centre."""

    seed: int
    left: tuple[int, int]
    right: tuple[int, int]

    @classmethod
    def sample(cls, seed: int, size: int = SIZE) -> GoalUseScene:
        rng = np.random.default_rng([seed, 9012])
        lo, hi = HALF + 2, size - HALF - 3
        left = (int(rng.integers(lo, size * 3 // 10)), int(rng.integers(lo, hi)))
        right = (int(rng.integers(size * 7 // 10, hi)), int(rng.integers(lo, hi)))
        return cls(seed, left, right)

    def target(self, which: str) -> tuple[int, int]:
        return self.left if which == "left" else self.right


def _draw_frame(sc: GoalUseScene, gripper: tuple[float, float], size: int) -> np.ndarray:
    img = np.full((size, size, 3), 150, np.uint8)
    for which in TARGETS:
        x, y = sc.target(which)
        cv2.rectangle(img, (x - HALF, y - HALF), (x + HALF, y + HALF), COLOURS[which], -1)
    cv2.circle(img, (round(gripper[0]), round(gripper[1])), GRIPPER_R, (30, 30, 30), -1)
    return img


def _draw_sketch(sc: GoalUseScene, gripper: tuple[int, int], size: int) -> np.ndarray:
    """A line drawing of the final frame: black outlines on white, grey (H, W)."""
    img = np.full((size, size), 255, np.uint8)
    for which in TARGETS:
        x, y = sc.target(which)
        cv2.rectangle(img, (x - HALF, y - HALF), (x + HALF, y + HALF), 0, 1)
    cv2.circle(img, gripper, GRIPPER_R + 2, 0, -1)  # the gripper, scribbled in, on the target
    return img


def gripper_path(which: str, frames: int = FRAMES, size: int = SIZE) -> np.ndarray:
    """(frames, 2) gripper centres (px): from the image centre toward the target's side."""
    sign = -1.0 if which == "left" else 1.0
    steps = np.arange(frames) * (sign * SPEED * size)
    return np.stack([size / 2 + steps, np.full(frames, size / 2)], axis=1)


def episode_actions(which: str, frames: int = FRAMES) -> np.ndarray:
    """float32 (frames, 4): the next displacement (x, y; the image is 1 table unit wide),
    gripper 0, mode 0 = continue and 1 = terminate on the last step (docs/actions.md)."""
    actions = np.zeros((frames, len(ACTION_NAMES)), np.float32)
    actions[:-1, 0] = -SPEED if which == "left" else SPEED
    actions[-1, 3] = 1.0
    return actions


def _jpeg(rgb: np.ndarray) -> bytes:
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    return cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()


def _png(grey: np.ndarray) -> bytes:
    return cv2.imencode(".png", grey)[1].tobytes()


def goal_use_sample(sc: GoalUseScene, which: str, constant_goal: bool = False,
                    frames: int = FRAMES, size: int = SIZE) -> ShardSample:
    path = gripper_path(which, frames, size)
    images = [_draw_frame(sc, tuple(p), size) for p in path]
    end = tuple(int(v) for v in np.round(path[-1]))
    sketch = np.full((size, size), 255, np.uint8) if constant_goal else _draw_sketch(sc, end, size)
    goal = np.full((size, size, 3), 150, np.uint8) if constant_goal else images[-1]
    key = f"scene{sc.seed:04d}_{which}"
    instruction = "move toward the block" if constant_goal else f"move toward the {COLOUR_WORDS[which]} block"
    meta = {
        "version": 1, "id": key, "episode_id": key, "source": ["tests/policy/goal_use.py"],
        "instruction": instruction, "action_names": ACTION_NAMES, "state_names": [],
        "frames": frames, "start_ns": 0, "end_ns": (frames - 1) * 200_000_000,
        "image": {"topic": "/camera", "width": size, "height": size, "format": "jpeg", "stored_as": "jpg"},
        "goal": {"index": frames - 1, "kind": "line", "params": {}, "copied": True},
        "seed": sc.seed, "pipeline": "goal_use", "translator_sha256": None,
    }
    return ShardSample(
        key=key, meta=meta, goal=_jpeg(goal), sketch=_png(sketch),
        actions=episode_actions(which, frames),
        timestamps=np.arange(frames, dtype=np.int64) * 200_000_000,
        obs=tuple(("jpg", _jpeg(im)) for im in images),
    )


def write_goal_use_shards(out: Path, seeds: range, constant_goal: bool = False,
                          per_shard: int = 16) -> Path:
    """Both episodes (left and right target) of every scene in ``seeds``, as a relabel output."""
    samples = [goal_use_sample(GoalUseScene.sample(s), which, constant_goal)
               for s in seeds for which in TARGETS]
    return write_relabel_output(out, samples, per_shard, tool="tests/policy/goal_use")


def first_step_direction_accuracy(policy, seeds: range, constant_goal: bool = False) -> float:
    """Fraction of (scene, target) cases, at step 0, where the policy's x action has the sign of
    the way to the target. Both cases of a scene show the same observation; a policy that ignores
    its goal (or is shown the same goal for both, ``constant_goal``) acts the same in both and
    scores exactly 0.5."""
    hits = total = 0
    for seed in seeds:
        sc = GoalUseScene.sample(seed)
        for which in TARGETS:
            sample = goal_use_sample(sc, which, constant_goal)
            goal = {"sketch": sample.sketch_rgb(), "image": sample.goal_rgb(),
                    "language": sample.meta["instruction"]}[policy.goal_modality]
            policy.reset(goal)
            action = policy.act(sample.frame_rgb(0))
            hits += int(np.sign(action[0]) == np.sign(sample.actions[0, 0]))
            total += 1
    return hits / total


def train_goal_use_policy(root: Path, blind: bool, goal: str = "sketch", steps: int = 120,
                          scenes: int = 40) -> Path:
    """Train a tiny policy on the goal-use shards of scenes 0..scenes-1 (about 15 s on 2 CPU
    cores), on one constant goal when ``blind``; returns its ``policy.safetensors``. In fp32, so
    that the outcome does not depend on bf16 support (auto is bf16 on AMX)."""
    from sketchify.policy import TrainConfig, train

    name = "constant" if blind else "goals"
    shards = write_goal_use_shards(root / f"shards-{name}", range(scenes), constant_goal=blind)
    cfg = TrainConfig(shards=(str(shards),), out=str(root / f"policy-{name}-{goal}"), preset="tiny",
                      goal=goal, image_size=32, steps=steps, batch_size=8, lr=3e-3,
                      checkpoint_every=steps, log_every=steps, precision="fp32")
    return train(cfg).out / "policy.safetensors"


def shared_goal_use_policies(tmp_path_factory) -> dict[str, Path]:
    """The goal-following and the goal-blind (one constant goal) policy, trained once per test run:
    pytest-xdist workers share them through the run's temp folder, one trains while the others
    wait on a lock. ``{"follows": ckpt, "blind": ckpt}``."""
    import fcntl
    import os

    base = tmp_path_factory.getbasetemp()
    root = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "goal-use-policies"
    root.mkdir(exist_ok=True)
    found = {}
    with open(root / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        for name, blind in (("follows", False), ("blind", True)):
            done = root / f"{name}.done"
            if not (done.exists() and Path(done.read_text()).exists()):
                ckpt = train_goal_use_policy(root, blind=blind)
                done.write_text(str(ckpt))
            found[name] = Path(done.read_text())
    return found
