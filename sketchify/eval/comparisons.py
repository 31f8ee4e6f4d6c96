"""Paired comparisons of the hypotheses (paper sec. IV) on the same scenarios.

Each row compares two arms (a policy, with a goal style in H2) on one (suite, skill, variant):
per scenario both ran, the difference a - b of one metric, its mean and a 95% percentile
bootstrap interval over scenarios (``metrics.compare``), and a verdict stating the ordering
measured and whether the interval excludes zero, whatever it is.

- H1: sketch vs image, sketch vs language (the paper: sketch ~ image ~ language);
- H2: each sketch type vs the line sketch (free-hand < line ~ colour ~ Sobel);
- H3: sketch vs image under distractors (sketch >> image);
- H4: sketch vs language per tier (sketch >> language).

Rows whose arms did not both run (a policy missing from the run) are left out.
"""

from __future__ import annotations

from dataclasses import dataclass

from sketchify.eval.metrics import PAIRED_METRICS, compare

# Metrics where a larger value is better; for the others (RMSE, excessive retry) smaller is.
HIGHER_IS_BETTER = ("success", "right_object")


@dataclass(frozen=True)
class Arm:
    policy: str  # PolicySpec.label
    goal_style: str | None = None  # None: the policy's one style in that suite

    def label(self) -> str:
        return self.policy if self.goal_style is None else f"{self.policy} ({self.goal_style})"


PAIRS: dict[str, tuple[tuple[Arm, Arm], ...]] = {
    "h1": ((Arm("sketch"), Arm("image")), (Arm("sketch"), Arm("language"))),
    "h2": tuple((Arm("sketch", s), Arm("sketch", "line")) for s in ("freehand", "color", "sobel", "dir")),
    "h3": ((Arm("sketch"), Arm("image")),),
    "h4": ((Arm("sketch"), Arm("language")),),
}


def _arm_episodes(episodes: list[dict], arm: Arm) -> list[dict]:
    return [e for e in episodes if e["policy"] == arm.policy
            and (arm.goal_style is None or e["goal_style"] == arm.goal_style)]


def verdict(a: str, b: str, diff: float, excludes_zero: bool) -> str:
    """"a < b (interval excludes 0)": the ordering of the means measured, and the interval."""
    op = ">" if diff > 0 else "<" if diff < 0 else "="
    return f"{a} {op} {b} (interval {'excludes' if excludes_zero else 'includes'} 0)"


def better(metric: str, diff: float) -> str | None:
    """Which arm the difference a - b favours ("a", "b"), or None for a tie."""
    if diff == 0:
        return None
    return "a" if (diff > 0) == (metric in HIGHER_IS_BETTER) else "b"


def comparisons(episodes: list[dict], seed: int) -> list[dict]:
    """Every paired comparison the episodes allow, in suite, skill, variant, pair, metric order."""
    cells: dict[tuple[str, str, str], list[dict]] = {}
    for e in episodes:
        cells.setdefault((e["suite"], e["skill"], e["variant"]), []).append(e)
    rows = []
    for (suite, skill, variant), eps in cells.items():
        for arm_a, arm_b in PAIRS.get(suite, ()):
            a_eps, b_eps = _arm_episodes(eps, arm_a), _arm_episodes(eps, arm_b)
            if not a_eps or not b_eps:
                continue
            for metric in PAIRED_METRICS:
                name = f"{suite}/{skill}/{variant}/{arm_a.label()}/{arm_b.label()}"
                row = compare(a_eps, b_eps, metric, seed, name)
                if row is None:
                    continue
                a, b = arm_a.label(), arm_b.label()
                rows.append({"hypothesis": suite, "skill": skill, "variant": variant, "a": a, "b": b,
                             **row, "better": better(metric, row["diff_mean"]),
                             "verdict": verdict(a, b, row["diff_mean"], row["excludes_zero"])})
    return rows
