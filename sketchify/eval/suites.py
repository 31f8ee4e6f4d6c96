"""The paper's four hypotheses (sec. IV) as lists of episodes.

- H1: every skill x N plain scenarios, each policy with its goal style.
- H2: move_near and open_drawer x the sketch types {freehand, line, color, sobel} (+ a sketch
  folder when ``--goal-style DIR``), for sketch policies; the baselines once per scenario.
- H3: move_near with 5-9 distractors added after the goal was made (variant
  ``distractors_after``), sketch policy vs image policy.
- H4: ambiguous language, sketch policy vs language policy: variants ``ambiguous`` (several of
  the named object), ``spatial`` ("the left apple") and ``rainbow`` ("complete the rainbow").
  ``ambiguous`` and ``spatial`` sample their scenes the same way (several instances of the named
  object), so scenario seed s of both would be one scene told two ways; ``spatial`` takes its
  seeds from its own block (TIER_SEEDS) so that each tier has scenes of its own.

Checkpoints run where their modality belongs: H1 every one, H2 the sketch policies, H3 the
sketch and image policies, H4 the sketch and language policies (others are left out of those
suites, so one run can hold all three modalities).

A unit of work is one scenario (its expert run once) with every episode that uses it.
"""

from __future__ import annotations

from dataclasses import dataclass

from sketchify.errors import UsageError
from sketchify.eval.config import (
    ACCEPTS,
    DEFAULT_STYLE,
    DIR_STYLE,
    NO_GOAL,
    SKETCH_STYLES,
    EvalConfig,
    PolicySpec,
)
from sketchify.eval.errors import EvalError

H2_SKILLS = ("move_near", "open_drawer")
H3_VARIANT = "distractors_after"
H4_VARIANTS = ("ambiguous", "spatial", "rainbow")
PAIRS = {"h3": ("sketch", "image"), "h4": ("sketch", "language")}
# First scenario seed of each H4 tier, added to --seed: T2's scenes are not T1's (see above).
# MAX_EPISODES (config) keeps a cell's seeds inside its block.
TIER_SEEDS = {"ambiguous": 0, "spatial": 500_000, "rainbow": 0}


@dataclass(frozen=True)
class EpisodeSpec:
    suite: str
    skill: str
    variant: str
    seed: int  # scenario seed
    policy: str  # PolicySpec.label
    goal_style: str

    @property
    def scenario_id(self) -> str:
        return f"{self.skill}-{self.variant}-{self.seed}"

    @property
    def key(self) -> str:
        """File-name-safe unique name of the episode."""
        return f"{self.suite}.{self.scenario_id}.{self.policy}.{self.goal_style}"


@dataclass(frozen=True)
class Unit:
    skill: str
    variant: str
    seed: int
    episodes: tuple[EpisodeSpec, ...]


def style_for(policy: PolicySpec, cfg: EvalConfig) -> str:
    """The goal style ``policy`` is fed outside H2: ``--goal-style`` where it can take it, else
    its modality's default; the baselines read no goal."""
    if policy.goal is None:
        return NO_GOAL
    wanted = cfg.goal_style if cfg.goal_dir is None else DIR_STYLE
    if wanted is not None and wanted in ACCEPTS[policy.goal]:
        return wanted
    return DEFAULT_STYLE[policy.goal]


def check_styles(cfg: EvalConfig, policies: list[PolicySpec]) -> None:
    """``--goal-style`` must suit the main policy (a checkpoint) or it is a usage error."""
    main = policies[0]
    if main.goal is None or cfg.goal_style is None:
        return
    wanted = DIR_STYLE if cfg.goal_dir is not None else cfg.goal_style
    if wanted not in ACCEPTS[main.goal]:
        shown = cfg.goal_style if cfg.goal_dir is None else f"{cfg.goal_style} (a sketch folder)"
        raise UsageError(
            f"--goal-style {shown}: {main.path} takes {main.goal} goals "
            f"({', '.join(ACCEPTS[main.goal])}), not {wanted}"
        )


def _variants_exist(suite: str, variants: tuple[str, ...]) -> None:
    from sketchify.sim.scenarios import VARIANTS

    missing = [v for v in variants if v not in VARIANTS]
    if missing:
        raise EvalError(
            f"suite {suite} needs scenario variant {missing[0]!r}, which sketchify.sim.scenarios "
            f"does not define (it has: {', '.join(VARIANTS)})"
        )


def _check_pair(suite: str, policies: list[PolicySpec]) -> None:
    checkpoints = [p for p in policies if p.kind == "checkpoint"]
    if not checkpoints:
        return  # baselines alone: nothing to compare, still a valid run
    want = PAIRS[suite]
    have = sorted(p.goal or "" for p in checkpoints)
    if not set(want) <= set(have):
        raise UsageError(
            f"suite {suite} compares {want[0]} and {want[1]} policies: give both as "
            f"--policy and --baseline-policy (got: {', '.join(have)})"
        )


def runs_in(suite: str, policy: PolicySpec) -> bool:
    """Whether ``policy`` has episodes in ``suite`` (see the module doc)."""
    if policy.kind != "checkpoint" or suite == "h1":
        return True
    if suite == "h2":
        return policy.goal == "sketch"
    return policy.goal in PAIRS[suite]


def _episodes(suite: str, skill: str, variant: str, seed: int, policies: list[PolicySpec],
              cfg: EvalConfig) -> list[EpisodeSpec]:
    out = []
    for p in policies:
        if not runs_in(suite, p):
            continue
        if suite == "h2" and p.goal == "sketch":
            styles = [*SKETCH_STYLES, *([DIR_STYLE] if cfg.goal_dir is not None else [])]
        else:
            styles = [style_for(p, cfg)]
        out += [EpisodeSpec(suite, skill, variant, seed, p.label, s) for s in styles]
    return out


def _suite_cells(suite: str, cfg: EvalConfig, policies: list[PolicySpec]) -> list[tuple[str, str]]:
    """(skill, variant) pairs of ``suite``."""
    from sketchify.sim.scene import TASKS

    if suite == "h1":
        return [(s, "plain") for s in (cfg.skills or TASKS)]
    if suite == "h2":
        if policies[0].kind == "checkpoint" and policies[0].goal != "sketch":
            raise UsageError(f"suite h2 compares sketch types: {policies[0].path} takes "
                             f"{policies[0].goal} goals")
        return [(s, "plain") for s in (cfg.skills or H2_SKILLS)]
    _check_pair(suite, policies)
    if suite == "h3":
        _variants_exist(suite, (H3_VARIANT,))
        return [(s, H3_VARIANT) for s in (cfg.skills or ("move_near",))]
    _variants_exist(suite, H4_VARIANTS)
    return [(s, v) for v in H4_VARIANTS for s in (cfg.skills or ("move_near",))]


def _check_skills(cfg: EvalConfig) -> None:
    from sketchify.sim.scene import TASKS

    for s in cfg.skills or ():
        if s not in TASKS:
            raise UsageError(f"--skills: unknown skill {s!r} (known: {', '.join(TASKS)})")


def plan(cfg: EvalConfig, policies: list[PolicySpec]) -> tuple[list[EpisodeSpec], list[Unit]]:
    """Every episode of the run in report order, and the units (one per scenario) that make them."""
    check_styles(cfg, policies)
    _check_skills(cfg)
    episodes: list[EpisodeSpec] = []
    for suite in cfg.suites:
        for skill, variant in _suite_cells(suite, cfg, policies):
            first = cfg.seed + (TIER_SEEDS[variant] if suite == "h4" else 0)
            for i in range(cfg.episodes):
                episodes += _episodes(suite, skill, variant, first + i, policies, cfg)
    units: dict[tuple[str, str, int], list[EpisodeSpec]] = {}
    for e in episodes:
        units.setdefault((e.skill, e.variant, e.seed), []).append(e)
    return episodes, [Unit(k[0], k[1], k[2], tuple(v)) for k, v in units.items()]
