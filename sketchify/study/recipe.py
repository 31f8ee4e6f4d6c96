"""The one training recipe of the study: demonstrations, relabelling and training, the same for
the three policies but for ``--goal`` (paper sec. IV: RT-Sketch, RT-1-Goal-Image and RT-1 are
one architecture trained on the same trajectories).

``RECIPE`` is examples/recipe_move_near.sh (read that script's header for why each value); the
recipe lives here in one place so that improving it changes the study too. ``GPU_RECIPE`` is
examples/recipe_six_skills_gpu.sh, for the ``full`` size. Each ``*_argv`` renders the command
line of one stage, so the study runs exactly what the scripts run.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from sketchify.errors import UsageError

GOALS = ("sketch", "image", "language")  # RT-Sketch, RT-1-Goal-Image, RT-1


@dataclass(frozen=True)
class Recipe:
    # sim record
    task: str = "move_near"  # a skill, or "all" (cycles through the six)
    episodes: int = 500
    record_seed: int = 0
    record_image_size: int = 128
    noise: float = 0.01  # DART: executed moves perturbed, labels stay the expert's
    wide_start: float = 0.4
    near_start: float = 0.0
    carry_start: float = 0.2
    # relabel
    pipeline: str = "pipelines/sim-recipe.toml"  # relative to the repository, or absolute
    relabel_seed: int = 0
    # train-policy
    preset: str = "sim"
    history: int = 1
    state: bool = True
    crop_scale: float = 1.0
    image_size: int = 80
    view: tuple[float, float, float] | None = (0.28, 0.33, 0.62)
    keypoints: int = 16
    keypoint_stride: int = 0  # 0: the preset's (8)
    chunk: int = 0  # 0: the preset's
    precision: str = "fp32"
    batch_size: int = 32  # windows per step over all ranks (0: the preset's per rank)
    lr: float = 2e-3  # 0: the preset's
    shuffle_buffer: int = 50_000
    steps: int = 7000
    checkpoint_every: int = 500
    train_seed: int = 0
    # Polyak averaging of the weights and DrQ's random shift (docs/experiments/sketch-policy.md:
    # 27/60 against 22/60 on held-out scenes, final distance 0.48x noop's against 0.62x).
    ema: float = 0.999
    shift_px: int = 2
    device: str = "cpu"
    # One single-threaded training process per core (torchrun, gloo) on CPU: for a network this
    # small a second process buys ~1.5x the samples per second, a second thread little.
    ranks: int = 2

    def __post_init__(self) -> None:
        if self.episodes < 1 or self.steps < 1:
            raise UsageError(f"recipe: episodes {self.episodes} and steps {self.steps} must be >= 1")
        if self.ranks < 1 or self.batch_size % self.ranks:
            raise UsageError(f"recipe: batch_size {self.batch_size} must split over ranks {self.ranks}")

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["view"] = None if self.view is None else list(self.view)
        return d

    def record_argv(self, out: str, workers: int) -> list[str]:
        return ["sim", "record", "--task", self.task, "--episodes", str(self.episodes),
                "--seed", str(self.record_seed), "--image-size", str(self.record_image_size),
                "--noise", str(self.noise), "--wide-start", str(self.wide_start),
                "--near-start", str(self.near_start), "--carry-start", str(self.carry_start),
                "--workers", str(workers), "--format", "mcap", "--out", out]

    def relabel_argv(self, demos: str, shards: str, pipeline: str, workers: int) -> list[str]:
        return ["relabel", demos, shards, "--pipeline", pipeline, "--workers", str(workers),
                "--seed", str(self.relabel_seed), "--no-progress"]

    def train_argv(self, shards: str, out: str, goal: str) -> list[str]:
        """``train-policy`` for one goal modality: the only argument that differs between the
        study's three policies is ``--goal``."""
        if goal not in GOALS:
            raise UsageError(f"goal {goal!r}: choose from {', '.join(GOALS)}")
        argv = ["train-policy", "--shards", shards, "--out", out, "--goal", goal, "--preset", self.preset,
                "--image-size", str(self.image_size), "--keypoints", str(self.keypoints),
                "--precision", self.precision, "--shuffle-buffer", str(self.shuffle_buffer),
                "--steps", str(self.steps), "--checkpoint-every", str(self.checkpoint_every),
                "--seed", str(self.train_seed), "--device", self.device]
        if self.batch_size:
            argv += ["--batch-size", str(self.batch_size // self.ranks)]
        if self.lr:
            argv += ["--lr", str(self.lr)]
        if self.history:
            argv += ["--history", str(self.history)]
        if self.chunk:
            argv += ["--chunk", str(self.chunk)]
        if self.keypoint_stride:
            argv += ["--keypoint-stride", str(self.keypoint_stride)]
        if self.state:
            argv.append("--state")
        if self.crop_scale:
            argv += ["--crop-scale", str(self.crop_scale)]
        if self.view is not None:
            argv += ["--view", ",".join(str(v) for v in self.view)]
        if self.ema:
            argv += ["--ema", str(self.ema)]
        if self.shift_px:
            argv += ["--shift-px", str(self.shift_px)]
        return argv


RECIPE = Recipe()

# examples/recipe_six_skills_gpu.sh: every skill, the `small` RT-1 at 128 px on one CUDA GPU.
GPU_RECIPE = Recipe(
    task="all", episodes=1200, noise=0.01, wide_start=0.0, near_start=0.0, carry_start=0.0,
    pipeline="pipelines/sim.toml", preset="small", history=0, state=False, crop_scale=0.0,
    image_size=128, view=None, keypoints=16, chunk=4, precision="auto", batch_size=0,
    lr=0.0, shuffle_buffer=512, steps=30_000, checkpoint_every=2000, ema=0.0, shift_px=0, device="cuda",
    ranks=1,
)
