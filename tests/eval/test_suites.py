"""Planning: which episodes each suite runs, and the usage errors that keep it honest."""

from __future__ import annotations

from pathlib import Path

import pytest

from sketchify.errors import UsageError
from sketchify.eval import suites
from sketchify.eval.config import EvalConfig, PolicySpec
from sketchify.eval.errors import EvalError

SKETCH = PolicySpec("sketch", "checkpoint", "s.safetensors", "sketch")
IMAGE = PolicySpec("image", "checkpoint", "i.safetensors", "image")
LANGUAGE = PolicySpec("language", "checkpoint", "l.safetensors", "language")
BASE = [PolicySpec(k, k) for k in ("expert", "noop", "random")]


def test_h1_every_skill_and_baselines_read_no_goal() -> None:
    cfg = EvalConfig(policy="s.safetensors", episodes=2)
    episodes, units = suites.plan(cfg, [SKETCH, *BASE])
    assert len(episodes) == 6 * 2 * 4 and len(units) == 12
    assert {e.goal_style for e in episodes if e.policy == "sketch"} == {"line"}
    assert {e.goal_style for e in episodes if e.policy != "sketch"} == {"none"}
    assert all(len(u.episodes) == 4 for u in units)  # one scenario serves all four policies


def test_h2_sketch_types_and_a_folder(tmp_path: Path) -> None:
    cfg = EvalConfig(policy="s.safetensors", suites=("h2",), episodes=1, goal_style=str(tmp_path))
    episodes, _ = suites.plan(cfg, [SKETCH, *BASE])
    styles = [e.goal_style for e in episodes if e.skill == "move_near" and e.policy == "sketch"]
    assert styles == ["line", "color", "sobel", "freehand", "dir"]
    assert {e.skill for e in episodes} == {"move_near", "open_drawer"}
    with pytest.raises(UsageError, match="h2 compares sketch types"):
        suites.plan(EvalConfig(policy="i", suites=("h2",)), [IMAGE])


def test_pairs_and_modalities() -> None:
    with pytest.raises(UsageError, match="sketch and image policies"):
        suites.plan(EvalConfig(policy="s", suites=("h3",)), [SKETCH, *BASE])
    with pytest.raises(UsageError, match="takes image goals"):
        suites.plan(EvalConfig(policy="i", goal_style="sobel"), [IMAGE])
    # --goal-style applies to the checkpoints that can take it; the other keeps its default
    cfg = EvalConfig(policy="s", baseline_policy="l", suites=("h1",), skills=("move_near",),
                     goal_style="freehand")
    episodes, _ = suites.plan(cfg, [SKETCH, LANGUAGE])
    assert [e.goal_style for e in episodes] == ["freehand", "language"] * 5


def test_missing_variant_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    from sketchify.sim import scenarios

    monkeypatch.setattr(scenarios, "VARIANTS", ("plain", "distractors", "ambiguous"))
    with pytest.raises(EvalError, match="needs scenario variant 'spatial'"):
        suites.plan(EvalConfig(policy="s", suites=("h4",)), [SKETCH, LANGUAGE])
    with pytest.raises(EvalError, match="variant 'distractors_after'"):
        suites.plan(EvalConfig(policy="expert", suites=("h3",)), BASE[:1])
