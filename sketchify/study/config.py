"""The study's sizes and configuration (frozen, validated once, echoed into ``study.json``).

A size fixes the recipe (``recipe.RECIPE`` on CPU, ``GPU_RECIPE`` for ``full``) and the number of
held-out scenarios per cell of each hypothesis:

- ``smoke``: a handful of demonstrations, a few dozen training steps, 2 scenarios per cell and
  short episodes; every stage and output, for the end-to-end test (its numbers mean nothing);
- ``default``: move_near with the CPU recipe as it is, >= 60 scenarios per cell for H1, H3 and
  each H4 tier, 30 per sketch type for H2 (open_drawer is left out of H2: the CPU recipe trains
  on move_near only, and a policy never shown a drawer tells nothing about sketch types);
- ``full``: the six skills with the GPU recipe (one CUDA GPU), H1 on every skill and H2 on
  move_near and open_drawer, the paper's protocol with the cells of ``default`` (the paper ran
  15 per skill, 5 per sketch type, 15 for H3 and for H4).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sketchify.errors import UsageError
from sketchify.study.recipe import GPU_RECIPE, RECIPE, Recipe


@dataclass(frozen=True)
class StudySize:
    name: str
    recipe: Recipe
    h1: int  # scenarios per skill
    h2: int  # scenarios per skill; each is run with every sketch type
    h3: int
    h4: int  # per tier (T1 ambiguous, T2 spatial, T3 rainbow)
    h1_skills: tuple[str, ...] = ("move_near",)
    h2_skills: tuple[str, ...] = ("move_near",)
    max_steps: int = 0  # eval's step limit (0: max(2 x the expert's steps, 40))

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["recipe"] = self.recipe.to_dict()
        return d


SIX_SKILLS = ("move_near", "knock_over", "place_upright", "open_drawer", "close_drawer", "pick_from_drawer")
SIZES = {
    "smoke": StudySize("smoke", dataclasses.replace(RECIPE, episodes=4, steps=30, checkpoint_every=30),
                       h1=2, h2=2, h3=2, h4=2, max_steps=12),
    "default": StudySize("default", RECIPE, h1=60, h2=30, h3=60, h4=60),
    "full": StudySize("full", GPU_RECIPE, h1=60, h2=30, h3=60, h4=60, h1_skills=SIX_SKILLS,
                      h2_skills=("move_near", "open_drawer")),
}


@dataclass(frozen=True)
class StudyConfig:
    out: str
    size: StudySize = field(default_factory=lambda: SIZES["default"])
    workers: int = 2  # processes for record, relabel and eval
    eval_seed: int = 0  # first scenario seed of every suite
    annotate: str | None = None  # a `sketchify annotate` folder: H2's hand-drawn goals
    translator: str | None = None  # T for relabel and eval's line / colour goals (default bundled)

    def __post_init__(self) -> None:
        from sketchify.eval.config import check_seed
        from sketchify.sim.scenarios import EVAL_SEED_BASE

        if self.workers < 1:
            raise UsageError(f"--workers {self.workers}: must be >= 1")
        check_seed(self.eval_seed)
        r = self.size.recipe
        # Demonstration i is sample_scene seed record_seed + i; eval scenes start at EVAL_SEED_BASE.
        if r.record_seed < 0 or r.record_seed + r.episodes > EVAL_SEED_BASE:
            raise UsageError(
                f"recipe: record seeds {r.record_seed}..{r.record_seed + r.episodes - 1} leave "
                f"0..{EVAL_SEED_BASE - 1}, the range kept apart from evaluation scenes"
            )
        if self.annotate is not None and not (Path(self.annotate) / "sketches").is_dir():
            raise UsageError(f"--annotate {self.annotate}: no sketches/ folder (sketchify annotate's output)")

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["size"] = self.size.to_dict()
        return d
