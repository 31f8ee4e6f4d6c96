"""The evaluation's configuration (frozen, validated once) and the policies it runs.

``EvalConfig`` holds every choice that shapes ``metrics.json``; ``identity()`` is the part that
does (worker count and the output directory do not), echoed into the file and hashed into each
episode's result so ``--resume`` never mixes runs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sketchify.errors import UsageError

SUITES = ("h1", "h2", "h3", "h4")
# ActionTokenizer.decode's readouts (named here too: importing sketchify.policy imports torch)
READOUTS = ("mode", "mean")
ENSEMBLE_DECAY = 0.5  # Policy's default (sketchify.policy.inference.ENSEMBLE_DECAY)
BASELINE_KINDS = ("expert", "noop", "random")
NAMED_STYLES = ("line", "color", "sobel", "freehand", "image", "language")
SKETCH_STYLES = ("line", "color", "sobel", "freehand")
DIR_STYLE = "dir"  # goal_style recorded for sketches read from a folder (--goal-style DIR)
NO_GOAL = "none"  # goal_style of the baselines: they read no goal
# What each goal modality can be fed. Sketch policies also take the goal image: training mixes
# it in (relabel's goal mix), as in the paper.
ACCEPTS = {
    "sketch": (*SKETCH_STYLES, DIR_STYLE, "image"),
    "image": ("image",),
    "language": ("language",),
}
DEFAULT_STYLE = {"sketch": "line", "image": "image", "language": "language"}
DEFAULT_IMAGE_SIZE = 128  # frames of a checkpoint that does not say its shards' size, and of baselines
MAX_EPISODES = 100_000  # scenario seeds per cell; H4's tiers are this far apart (suites.TIER_SEEDS)


@dataclass(frozen=True)
class PolicySpec:
    """One policy of the run, as tables name it."""

    label: str  # "expert" | "noop" | "random" | "sketch" | "image" | "language" (+ "-2" on a clash)
    kind: str  # "checkpoint" or a baseline kind
    path: str | None = None  # the checkpoint as given
    goal: str | None = None  # the checkpoint's goal modality; None for baselines
    sha256: str | None = None  # of the checkpoint file

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class EvalConfig:
    policy: str  # a checkpoint path or a baseline kind
    suites: tuple[str, ...] = ("h1",)
    skills: tuple[str, ...] | None = None  # None: the suite's own skills
    episodes: int = 5  # scenarios per (suite, skill, variant); the paper used 15
    goal_style: str | None = None  # None: the policy modality's default; a path: a sketch folder
    translator: str | None = None  # None: the bundled default T
    # Further checkpoints run on the same scenarios: H3 pairs a sketch with an image policy, H4 a
    # sketch with a language policy, H1 runs them all.
    baseline_policies: tuple[str, ...] = ()
    baselines: bool = True  # run expert, noop and random next to a checkpoint
    seed: int = 0  # first scenario seed; also seeds random, freehand and the bootstrap
    # Camera frames (what the policy is fed; RMSE is in these pixels). None: the frame size the
    # checkpoints were trained on (evaluate.prepare resolves it before anything runs).
    image_size: int | None = None
    max_steps: int = 0  # 0: max(2 x expert steps, 40), at most the simulator's MAX_STEPS
    threads: int = 1  # torch threads per worker (part of the identity: float reduction order)
    # How a checkpoint's token distribution becomes an action (ActionTokenizer.decode): "mode",
    # RT-1's most likely token, or "mean", the expected bin over the mode's neighbourhood.
    readout: str = "mode"
    # ACT's temporal ensemble of a chunked policy: the chunk predicted ``age`` steps ago weighs
    # exp(-ensemble_decay * age) (the newest weighs 1); larger: the newest prediction dominates.
    ensemble_decay: float = ENSEMBLE_DECAY
    strips: bool = True  # write a rollout strip PNG per episode
    workers: int = 1  # worker processes (not part of the identity: results do not depend on it)

    def __post_init__(self) -> None:
        for s in self.suites:
            if s not in SUITES:
                raise UsageError(f"--suite {s!r}: choose from {', '.join(SUITES)} or all")
        if not self.suites:
            raise UsageError("--suite: no suite given")
        if not 1 <= self.episodes <= MAX_EPISODES:
            raise UsageError(f"--episodes {self.episodes}: must be 1..{MAX_EPISODES}")
        check_seed(self.seed)
        if self.image_size is not None and not 32 <= self.image_size <= 512:
            raise UsageError(f"--image-size {self.image_size}: must be 32..512")
        if self.max_steps < 0:
            raise UsageError(f"--max-steps {self.max_steps}: must be >= 0")
        if not 0.0 <= self.ensemble_decay <= 100.0:
            raise UsageError(f"--ensemble-decay {self.ensemble_decay}: must be in [0, 100]")
        if self.readout not in READOUTS:
            raise UsageError(f"--readout {self.readout!r}: choose from {', '.join(READOUTS)}")
        if self.workers < 1 or self.threads < 1:
            raise UsageError(f"--workers {self.workers} / --threads {self.threads}: must be >= 1")
        style = self.goal_style
        if style is not None and style not in NAMED_STYLES and not Path(style).is_dir():
            raise UsageError(
                f"--goal-style {style!r}: not a style ({', '.join(NAMED_STYLES)}) nor a sketch folder"
            )

    @property
    def goal_dir(self) -> Path | None:
        """The sketch folder of ``--goal-style DIR``."""
        if self.goal_style is None or self.goal_style in NAMED_STYLES:
            return None
        return Path(self.goal_style)

    def identity(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.pop("workers")
        # the read-out before there was a choice: old runs' identities stay, and they resume
        if self.readout == "mode" and self.ensemble_decay == ENSEMBLE_DECAY:
            d.pop("readout")
            d.pop("ensemble_decay")
        d["suites"] = list(self.suites)
        d["skills"] = None if self.skills is None else list(self.skills)
        d["baseline_policies"] = list(self.baseline_policies)
        return d

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(self.identity(), sort_keys=True).encode()).hexdigest()


def check_seed(seed: int) -> None:
    """Refuse a first scenario seed whose scenes overlap the ones ``sim record`` trains on.

    Scenario seed s draws its scene from ``sample_scene`` seeds EVAL_SEED_BASE + s * ATTEMPTS ..
    + ATTEMPTS - 1 (sim/scenarios.py); ``sim record`` draws episode i from ``sample_scene`` seed
    ``--seed + i``, small numbers below EVAL_SEED_BASE. A negative s reaches down into them
    (s = -EVAL_SEED_BASE / ATTEMPTS is record's seed 0), and the policy would be tested on the
    scenes it was trained on."""
    from sketchify.sim.scenarios import ATTEMPTS, EVAL_SEED_BASE

    if seed < 0:
        lowest = EVAL_SEED_BASE + seed * ATTEMPTS
        shown = f"scene seed {lowest}" if lowest >= 0 else "negative scene seeds"
        raise UsageError(
            f"--seed {seed}: its scenarios start at {shown}, inside the range sim record uses for "
            f"training scenes (0..{EVAL_SEED_BASE - 1}); evaluation seeds must be >= 0"
        )
