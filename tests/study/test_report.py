"""study.json and report.md from eval runs' metrics (synthetic episodes through the evaluator's own
summaries and paired comparisons; tiny untrained checkpoints): schema, verdicts, the paper beside."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from eval.conftest import save_tiny_checkpoint

from sketchify.eval.comparisons import comparisons
from sketchify.eval.metrics import summarize
from sketchify.study.config import SIZES, StudyConfig
from sketchify.study.report import build
from sketchify.study.stages import Layout, plan_stages

SCHEMA = Path(__file__).parents[2] / "sketchify" / "schemas" / "study.schema.json"
N = 12


def _episode(suite: str, variant: str, seed: int, policy: str, style: str, success: bool,
             rmse: float) -> dict:
    return {"suite": suite, "policy": policy, "skill": "move_near", "scenario": f"move_near-{variant}-{seed}",
            "variant": variant, "goal_style": style, "success": success, "rmse_px": rmse,
            "final_rmse_px": rmse + 1.0, "best_frame": 3, "excessive_retry": False,
            "right_object": success, "steps": 10, "error": None}


def _episodes(rng: np.random.Generator) -> dict[str, list[dict]]:
    """H3: the sketch policy succeeds on 10 of 12 scenes, the image policy on 2; elsewhere even."""
    out: dict[str, list[dict]] = {"h1": [], "h3-h4": [], "h2": []}
    arms = {"h1": [("sketch", "line"), ("image", "image"), ("language", "language"), ("noop", "none")],
            "h3": [("sketch", "line"), ("image", "image")],
            "h4": [("sketch", "line"), ("language", "language")]}
    for suite, variants in (("h1", ["plain"]), ("h3", ["distractors_after"]),
                            ("h4", ["ambiguous", "spatial", "rainbow"])):
        for v in variants:
            for i in range(N):
                for pol, style in arms[suite]:
                    ok = (i < 10) if (suite == "h3" and pol == "sketch") else (i < 2 if suite == "h3" else i % 2 == 0)
                    out["h1" if suite == "h1" else "h3-h4"].append(_episode(suite, v, i, pol, style, ok and pol != "noop",
                                                    float(rng.uniform(2, 20))))
    for i in range(N):
        for style in ("line", "color", "sobel", "freehand"):
            out["h2"].append(_episode("h2", "plain", i, "sketch", style, i % 3 == 0, float(rng.uniform(2, 20))))
    return out


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("study")
    cfg = StudyConfig(out=str(out), size=SIZES["default"])
    lay = Layout(out)
    for g in ("sketch", "image", "language"):
        lay.policy_dir(g).mkdir(parents=True)
        save_tiny_checkpoint(lay.policy(g), g)
    for run, eps in _episodes(np.random.default_rng(0)).items():
        metrics = {"version": 1, "suite": run, "seed": 0, "image_size": 128, "episodes": eps,
                   "summary": summarize(eps, 0), "comparisons": comparisons(eps, 0)}
        lay.eval_dir(run).mkdir(parents=True)
        (lay.eval_dir(run) / "metrics.json").write_text(json.dumps(metrics))
    stages = [{"stage": s.name, "wall_s": 60.0, "rc": 0, "resumed": False, "skipped": False}
              for s in plan_stages(cfg)]
    return out, build(cfg, stages)


def test_study_json_is_valid_and_points_at_its_runs(study) -> None:
    out, s = study
    assert json.loads((out / "study.json").read_text()) == s
    jsonschema.validate(s, json.loads(SCHEMA.read_text()))
    assert s["evals"]["h3"]["metrics"] == "eval/h3-h4/metrics.json"
    assert s["evals"]["h2"]["scenarios"] == N and s["evals"]["h4"]["scenarios"] == 3 * N
    assert {c["metrics"][0] for c in s["comparisons"] if c["hypothesis"] == "h2"} == {"eval/h2/metrics.json"}
    assert s["total_minutes"] == len(s["stages"]) * 1.0
    assert s["policies"]["sketch"]["step"] == 0 and len(s["policies"]["image"]["sha256"]) == 64


def test_verdicts_state_the_measured_ordering(study) -> None:
    _, s = study
    h3 = {c["metric"]: c for c in s["comparisons"] if c["hypothesis"] == "h3"}
    assert h3["success"]["diff_mean"] == round(8 / 12, 4)
    assert h3["success"]["verdict"] == "sketch > image (interval excludes 0)"
    assert s["verdicts"]["h3"][0].startswith("**move_near / distractors_after, sketch vs image** (n = 12): "
                                             "success: sketch > image, +0.67")
    # H1's successes are equal scene by scene: the paired difference is exactly 0
    h1 = [c for c in s["comparisons"] if c["hypothesis"] == "h1" and c["metric"] == "success"]
    assert {c["verdict"] for c in h1} == {"sketch = image (interval includes 0)",
                                          "sketch = language (interval includes 0)"}
    assert len(s["verdicts"]["h4"]) == 3  # one line per tier


def test_report_puts_the_paper_beside_ours(study) -> None:
    out, _ = study
    report = (out / "report.md").read_text()
    for text in ("## H1", "## H2", "## H3", "## H4", "real robot, human labels", "simulator, automatic metrics",
                 "| move_near | sketch (RT-Sketch) | 3.49 ± 1.38 |", "| move_near | freehand | 7.21 ± 2.76 |",
                 "image / sketch = 1.66", "spatial (Q2) 1.63x", "semantic (Q1) 2.39x",
                 "![paired differences](plots/paired.png)"):
        assert text in report, text
    assert (out / "plots" / "paired.png").stat().st_size > 0
