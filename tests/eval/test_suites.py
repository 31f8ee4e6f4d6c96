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
    cfg = EvalConfig(policy="s", baseline_policies=("l",), suites=("h1",), skills=("move_near",),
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


def test_h4_tiers_have_their_own_scenes() -> None:
    from sketchify.sim.scenarios import _scene_for

    cfg = EvalConfig(policy="s", baseline_policies=("l",), suites=("h4",), episodes=3)
    _, units = suites.plan(cfg, [SKETCH, LANGUAGE])
    seeds = {v: {u.seed for u in units if u.variant == v} for v in suites.H4_VARIANTS}
    assert seeds["ambiguous"] == {0, 1, 2} and not seeds["ambiguous"] & seeds["spatial"]
    # The first scene draw of each T2 scenario is not any T1 scenario's
    t1 = {_scene_for("move_near", "ambiguous", s, 0).placements for s in seeds["ambiguous"]}
    t2 = {_scene_for("move_near", "spatial", s, 0).placements for s in seeds["spatial"]}
    assert not t1 & t2


def test_one_run_holds_all_three_modalities() -> None:
    """Each checkpoint runs in the suites its modality belongs to (H1 all, H2 sketch, H3 sketch
    and image, H4 sketch and language)."""
    cfg = EvalConfig(policy="s", baseline_policies=("i", "l"), suites=("h1", "h2", "h3", "h4"),
                     skills=("move_near",), episodes=1)
    episodes, _ = suites.plan(cfg, [SKETCH, IMAGE, LANGUAGE])
    ran = {s: {e.policy for e in episodes if e.suite == s} for s in ("h1", "h2", "h3", "h4")}
    assert ran == {"h1": {"sketch", "image", "language"}, "h2": {"sketch"},
                   "h3": {"sketch", "image"}, "h4": {"sketch", "language"}}


def test_seeds_that_reach_training_scenes_are_refused() -> None:
    with pytest.raises(UsageError, match=r"--seed -1: .*scene seed 999992, inside the range sim record"):
        EvalConfig(policy="expert", seed=-1)
    with pytest.raises(UsageError, match="negative scene seeds"):
        EvalConfig(policy="expert", seed=-10**6)
    EvalConfig(policy="expert", seed=0)  # scene seeds from EVAL_SEED_BASE: never a training scene
