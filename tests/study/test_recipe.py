"""The study's one recipe: the three policies differ only in --goal, and the recipe is the one
examples/recipe_move_near.sh runs."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from sketchify.errors import UsageError
from sketchify.study.config import SIZES, StudyConfig
from sketchify.study.recipe import GOALS, RECIPE, Recipe
from sketchify.study.stages import plan_stages

SCRIPT = Path(__file__).parents[2] / "examples" / "recipe_move_near.sh"


def _script_command(name: str) -> list[str]:
    """The script's ``sketchify NAME`` command line with its ${VAR:-default} values filled in."""
    text = SCRIPT.read_text()
    defaults = dict(re.findall(r'(\w+)="\$\{\w+:-([^}]*)\}"', text))  # e.g. steps="${STEPS:-7000}"
    joined = text.replace("\\\n", " ")
    line = next(ln for ln in joined.splitlines() if re.search(rf"(^|-m )sketchify {name}\b", ln.strip()))
    line = re.sub(r"\$\(\( 32 / workers \)\)", str(32 // int(defaults["workers"])), line)
    line = re.sub(r'"?\$(\w+)"?', lambda m: defaults.get(m[1], m[0]), line)
    words = shlex.split(line)
    return words[words.index(name.split()[0]):]


def _value(text: str) -> str | float:
    try:
        return float(text)  # "2e-3" and "0.002" are one value
    except ValueError:
        return text


def _flags(argv: list[str]) -> dict[str, str | float | bool]:
    out: dict[str, str | float | bool] = {}
    for i, w in enumerate(argv):
        if w.startswith("--"):
            nxt = argv[i + 1] if i + 1 < len(argv) else "--"
            out[w] = True if nxt.startswith("--") else _value(nxt)
    return out


def test_training_matches_the_move_near_script() -> None:
    ours = _flags(RECIPE.train_argv("S", "O", "sketch"))
    theirs = _flags(_script_command("train-policy"))
    for flag in ("--shards", "--out"):
        theirs.pop(flag)
    assert theirs == {k: v for k, v in ours.items() if k not in ("--shards", "--out", "--goal", "--device")}


def test_record_matches_the_move_near_script() -> None:
    ours = _flags(RECIPE.record_argv("D", 2))
    theirs = _flags(_script_command("sim record"))
    assert {k: v for k, v in theirs.items() if k != "--out"} == {k: v for k, v in ours.items() if k != "--out"}


def test_the_three_policies_differ_only_in_goal() -> None:
    stages = {s.name: s for s in plan_stages(StudyConfig(out="/tmp/x", size=SIZES["default"]))}
    argvs = [list(stages[f"train-{g}"].argv) for g in GOALS]
    for g, argv in zip(GOALS, argvs, strict=True):
        i = argv.index("--goal")
        assert argv[i + 1] == g
        assert [w for k, w in enumerate(argv) if k != i + 1 and w != f"/tmp/x/policies/{g}"] == \
               [w for k, w in enumerate(argvs[0]) if k != i + 1 and w != "/tmp/x/policies/sketch"]


def test_cell_sizes_and_seed_ranges() -> None:
    d = SIZES["default"]
    assert d.h1 >= 60 and d.h3 >= 60 and d.h4 >= 60 and d.h2 >= 30 and d.recipe == RECIPE
    assert SIZES["full"].h1_skills.__len__() == 6 and SIZES["full"].recipe.device == "cuda"
    import dataclasses

    big = dataclasses.replace(SIZES["smoke"], recipe=Recipe(record_seed=999_990, episodes=20))
    with pytest.raises(UsageError, match=r"record seeds 999990..1000009 leave 0..999999"):
        StudyConfig(out="/tmp/x", size=big)
    with pytest.raises(UsageError, match="--seed -2"):
        StudyConfig(out="/tmp/x", eval_seed=-2)
