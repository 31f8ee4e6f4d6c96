"""examples/recipe_move_near.sh runs end to end (tiny sizes: its flags and stages, not its score;
docs/experiments/recipe_move_near.md has the full run's figures)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("pybullet")

REPO = Path(__file__).parents[2]


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_move_near_recipe_runs_every_stage(tmp_path):
    bin_dir = str(Path(sys.executable).parent)  # sketchify and torchrun of this environment
    env = {**os.environ, "PATH": bin_dir + os.pathsep + os.environ.get("PATH", ""),
           "EPISODES": "3", "STEPS": "3", "EVAL_EPISODES": "1", "WORKERS": "2"}
    out = tmp_path / "run"
    result = subprocess.run(["bash", str(REPO / "examples" / "recipe_move_near.sh"), str(out)],
                            env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    for stage in ("1/4", "2/4", "3/4", "4/4", "done"):
        assert f"== {stage}" in result.stderr
    assert (out / "policy" / "policy.safetensors").stat().st_size > 0
    metrics = json.loads((out / "eval" / "metrics.json").read_text())
    assert {e["policy"] for e in metrics["episodes"]} == {"sketch", "expert", "noop", "random"}
    assert metrics["image_size"] == 128
