"""``sketchify study --size smoke`` end to end: every stage, study.json valid against its schema,
the report's sections, and a second run that skips every stage (tiny sizes: the plumbing, not
the policies' skill)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import pytest

pytest.importorskip("pybullet")

REPO = Path(__file__).parents[2]
SCHEMA = REPO / "sketchify" / "schemas" / "study.schema.json"


def _study(out: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-m", "sketchify", "study", str(out), "--size", "smoke"],
                          env=env, capture_output=True, text=True, timeout=3600)


@pytest.fixture(scope="module")
def smoke(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, float, subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp("study") / "run"
    t = time.perf_counter()
    result = _study(out)
    assert result.returncode == 0, result.stderr[-3000:]
    return out, time.perf_counter() - t, result


@pytest.mark.slow
def test_smoke_study_writes_every_output(smoke) -> None:
    out, wall, result = smoke
    print(f"smoke study: {wall:.0f} s")
    study = json.loads((out / "study.json").read_text())
    jsonschema.validate(study, json.loads(SCHEMA.read_text()))
    assert [s["stage"] for s in study["stages"]] == [
        "record", "relabel", "train-sketch", "train-image", "train-language", "eval-h1", "eval-h3-h4", "eval-h2"]
    assert not any(s["skipped"] for s in study["stages"])
    # every hypothesis has its paired comparisons, on the metrics the issue names
    pairs = {(c["hypothesis"], c["variant"], c["a"], c["b"]) for c in study["comparisons"]}
    assert pairs == {
        ("h1", "plain", "sketch", "image"), ("h1", "plain", "sketch", "language"),
        ("h2", "plain", "sketch (freehand)", "sketch (line)"), ("h2", "plain", "sketch (color)", "sketch (line)"),
        ("h2", "plain", "sketch (sobel)", "sketch (line)"),
        ("h3", "distractors_after", "sketch", "image"),
        ("h4", "ambiguous", "sketch", "language"), ("h4", "spatial", "sketch", "language"),
        ("h4", "rainbow", "sketch", "language"),
    }
    assert {c["metric"] for c in study["comparisons"]} == {
        "success", "final_rmse_px", "rmse_px", "right_object", "excessive_retry"}
    assert all(c["n"] == 2 for c in study["comparisons"])  # the smoke size's cells, paired
    assert {s: e["scenarios"] for s, e in study["evals"].items()} == {"h1": 2, "h2": 2, "h3": 2, "h4": 6}
    # the baselines (ceiling and floors) run in H1 only: H2-H4 compare policies
    ran = {s: {c["policy"] for c in study["cells"] if c["suite"] == s} for s in ("h1", "h3", "h4")}
    assert ran == {"h1": {"sketch", "image", "language", "expert", "noop", "random"},
                   "h3": {"sketch", "image"}, "h4": {"sketch", "language"}}
    for g, p in study["policies"].items():
        assert (out / p["path"]).exists() and p["step"] == 10, g
    report = (out / "report.md").read_text()
    for heading in ("## H1", "## H2", "## H3", "## H4", "Beside the paper", "real robot, human labels",
                    "simulator, automatic metrics", "**Verdicts**", "3.49 ± 1.38", "7.21 ± 2.76"):
        assert heading in report, heading
    for rel in ["plots/paired.png", *(s["sheet"] for s in study["strips"].values())]:
        assert (out / rel).stat().st_size > 0
    assert set(study["strips"]) == {"h1", "h2", "h3", "h4"}
    assert "h1 move_near/plain: success:" in result.stdout


@pytest.mark.slow
def test_a_second_run_skips_every_stage(smoke) -> None:
    out, _, _ = smoke
    before = (out / "study.json").read_text()
    result = _study(out)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stderr.count("skipped") == 8
    study = json.loads((out / "study.json").read_text())
    assert all(s["skipped"] for s in study["stages"])
    assert study["comparisons"] == json.loads(before)["comparisons"]
