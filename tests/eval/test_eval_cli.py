"""``sketchify eval`` end to end in the simulator (tiny: 64 px frames, 1 scenario per skill)."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from procs import spawned_workers

from sketchify.cli import main
from sketchify.eval import agents

SCHEMA = Path(__file__).parents[2] / "sketchify" / "schemas" / "eval-metrics.schema.json"
# Cheap scenarios (short experts) for the plumbing tests.
SMALL = ["--skills", "knock_over,open_drawer", "--episodes", "1", "--image-size", "64",
         "--max-steps", "6"]


def _metrics(out: Path) -> dict:
    metrics = json.loads((out / "metrics.json").read_text())
    jsonschema.validate(metrics, json.loads(SCHEMA.read_text()))
    return metrics


def test_checkpoint_with_baselines_expert_beats_noop(checkpoints, tmp_path: Path) -> None:
    out = tmp_path / "e"
    rc = main(["eval", "--policy", str(checkpoints["sketch"]), "--skills", "open_drawer",
               "--episodes", "1", "--image-size", "64", "--out", str(out)])
    assert rc == 0
    metrics = _metrics(out)
    by = {e["policy"]: e for e in metrics["episodes"]}
    assert set(by) == {"sketch", "expert", "noop", "random"}
    assert by["sketch"]["goal_style"] == "line" and by["expert"]["goal_style"] == "none"
    assert metrics["translator"]["sha256"]  # line goals went through T
    assert by["expert"]["success"] and not by["noop"]["success"]
    assert by["expert"]["rmse_px"] <= 2.0 < by["noop"]["rmse_px"]
    assert by["expert"]["right_object"] and not by["noop"]["right_object"]
    assert by["noop"]["steps"] == by["noop"]["step_limit"]  # noop never terminates
    assert by["expert"]["steps"] < by["expert"]["step_limit"]
    report = (out / "report.md").read_text()
    assert "Table I" in report and "![plot_h1_rmse.png](plot_h1_rmse.png)" in report
    for name in ("plot_h1_success.png", "plot_h1_rmse.png", "run.json"):
        assert (out / name).stat().st_size > 0
    strips = sorted(p.name for p in (out / "strips").iterdir())
    assert len(strips) == 4 and "h1.open_drawer-plain-0.sketch.line.png" in strips


@pytest.fixture(scope="module")
def small(checkpoints) -> list[str]:
    """A checkpoint with the three baselines on two cheap scenarios, 6 steps."""
    return [*SMALL, "--policy", str(checkpoints["sketch"])]


@pytest.fixture(scope="module")
def reference(small: list[str], tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ref") / "e"
    assert main(["eval", *small, "--out", str(out)]) == 0
    return out


def test_workers_do_not_change_the_bytes(small: list[str], reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "w2"
    assert main(["eval", *small, "--workers", "2", "--out", str(out)]) == 0
    assert (out / "metrics.json").read_bytes() == (reference / "metrics.json").read_bytes()
    metrics = _metrics(out)
    assert metrics["policy"]["kind"] == "checkpoint" and len(metrics["episodes"]) == 8


def test_resume_redoes_only_what_is_missing(small: list[str], reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "r"
    shutil.copytree(reference, out)
    (out / "metrics.json").unlink()
    files = sorted((out / "episodes").iterdir())
    files[0].write_text("{ half a file")  # damaged: redone
    assert main(["eval", *small, "--out", str(out), "--resume"]) == 0
    assert (out / "metrics.json").read_bytes() == (reference / "metrics.json").read_bytes()
    assert json.loads((out / "run.json").read_text())["resumed_episodes"] == len(files) - 1


def test_resume_after_kill_9(small: list[str], reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "k"
    cmd = [sys.executable, "-m", "sketchify", "eval", *small, "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not list((out / "episodes").glob("*.json")) and proc.poll() is None:
            assert time.monotonic() < deadline
            time.sleep(0.05)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert main(["eval", *small, "--out", str(out), "--resume"]) == 0
    assert (out / "metrics.json").read_bytes() == (reference / "metrics.json").read_bytes()


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_a_dead_worker_stops_the_run_and_resume_finishes_it(small: list[str], reference: Path,
                                                            tmp_path: Path) -> None:
    """A worker killed mid-run (OOM killer, kill -9) is an error of one line, not a run waiting
    forever for its lost episodes; the episodes finished before it are kept, and --resume then
    completes the same bytes (docs/design.md, "Faults")."""
    out = tmp_path / "d"
    cmd = [sys.executable, "-m", "sketchify", "eval", *small, "--workers", "2", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        # mid-run: an episode is finished (it must survive the kill) and others are not
        deadline = time.monotonic() + 120
        while not list((out / "episodes").glob("*.json")) and proc.poll() is None:
            assert time.monotonic() < deadline, "no episode finished"
            time.sleep(0.01)
        workers = spawned_workers(proc.pid)
        assert workers and proc.poll() is None, "the run ended before the kill"
        os.kill(workers[0], signal.SIGKILL)
        killed = time.monotonic()
        _, err = proc.communicate(timeout=60)
        took = time.monotonic() - killed
    finally:
        proc.kill()
    # sketchify's lines (the progress bar, redrawn with \r, shares stderr)
    lines = [line.rpartition("\r")[2] for line in err.splitlines() if "sketchify" in line]
    assert proc.returncode == 1 and len(lines) == 1 and lines[0].startswith("sketchify eval: "), err
    assert "died" in lines[0] and "--resume" in lines[0] and took < 30, (took, err)
    kept = _episode_digests(out)
    assert kept and len(kept) < len(_episode_digests(reference))
    assert main(["eval", *small, "--workers", "2", "--out", str(out), "--resume"]) == 0
    assert (out / "metrics.json").read_bytes() == (reference / "metrics.json").read_bytes()
    after = _episode_digests(out)
    assert {k: after[k] for k in kept} == kept  # reused as they were, not run again
    assert json.loads((out / "run.json").read_text())["resumed_episodes"] == len(kept)


def _episode_digests(out: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted((out / "episodes").glob("*.json"))}


class _NanOnKnockOver:
    """A policy that breaks on one skill: its rollout must fail alone."""

    needs_observation = False

    def __init__(self, rng: np.random.Generator) -> None:
        self.skill = ""

    def reset(self, goal, scenario, world) -> None:
        self.skill = scenario.skill

    def act(self, observation):
        a = np.zeros(11, np.float32)
        if self.skill == "knock_over":
            a[0] = np.nan
        return a


def test_a_nan_action_fails_one_episode(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                        capsys: pytest.CaptureFixture) -> None:
    monkeypatch.setitem(agents.AGENTS, "nan", _NanOnKnockOver)
    out = tmp_path / "nan"
    assert main(["eval", *SMALL, "--policy", "nan", "--out", str(out)]) == 3
    eps = {e["skill"]: e for e in _metrics(out)["episodes"]}
    assert "non-finite action" in eps["knock_over"]["error"] and not eps["knock_over"]["success"]
    assert eps["open_drawer"]["error"] is None and eps["open_drawer"]["steps"] == 6
    assert "1 episode(s) failed" in capsys.readouterr().err
    assert "Failed episodes" in (out / "report.md").read_text()


def test_sketch_folder_missing_one_sketch(checkpoints, tmp_path: Path) -> None:
    import cv2

    folder = tmp_path / "drawn"
    (folder / "sketches").mkdir(parents=True)
    sketch = np.full((64, 64, 3), 255, np.uint8)
    cv2.rectangle(sketch, (20, 20), (40, 40), (0, 0, 0), 2)
    cv2.imwrite(str(folder / "sketches" / "open_drawer-plain-0_00.png"), sketch)
    out = tmp_path / "dir"
    rc = main(["eval", "--policy", str(checkpoints["sketch"]), "--skills", "knock_over,open_drawer",
               "--episodes", "1", "--image-size", "64", "--max-steps", "3", "--no-baselines",
               "--goal-style", str(folder), "--out", str(out)])
    assert rc == 3
    eps = {e["skill"]: e for e in _metrics(out)["episodes"]}
    assert "no sketch for scenario knock_over-plain-0" in eps["knock_over"]["error"]
    assert eps["open_drawer"]["error"] is None and eps["open_drawer"]["goal_style"] == "dir"


def test_h4_pairs_sketch_with_language(checkpoints, monkeypatch: pytest.MonkeyPatch,
                                       tmp_path: Path) -> None:
    from sketchify.eval import suites

    # The ambiguous variant exists today; the spatial and rainbow ones come with eval-offline.
    monkeypatch.setattr(suites, "H4_VARIANTS", ("ambiguous",))
    out = tmp_path / "h4"
    rc = main(["eval", "--policy", str(checkpoints["sketch"]), "--baseline-policy",
               str(checkpoints["language"]), "--suite", "h4", "--episodes", "1", "--image-size", "64",
               "--max-steps", "2", "--no-baselines", "--out", str(out)])
    assert rc == 0
    metrics = _metrics(out)
    assert [(e["policy"], e["goal_style"], e["variant"]) for e in metrics["episodes"]] == [
        ("sketch", "line", "ambiguous"), ("language", "language", "ambiguous")]
    assert "H4: ambiguous language" in (out / "report.md").read_text()
    assert (out / "strips" / "h4.move_near-ambiguous-0.language.language.png").is_file()


def test_bad_checkpoint_one_line_exit_1(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["eval", "--policy", str(tmp_path / "nothing"), "--out", str(tmp_path / "o")]) == 2
    assert "no such checkpoint, nor a baseline" in capsys.readouterr().err
    bad = tmp_path / "policy.safetensors"
    bad.write_bytes(b"not a checkpoint at all")
    assert main(["eval", "--policy", str(bad), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0]
    assert not (tmp_path / "o").exists()


def test_style_the_policy_cannot_take_exit_2(checkpoints, tmp_path: Path,
                                             capsys: pytest.CaptureFixture) -> None:
    assert main(["eval", "--policy", str(checkpoints["image"]), "--goal-style", "freehand",
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "freehand" in err[0] and "image" in err[0]
    assert main(["eval", "--policy", str(checkpoints["language"]), "--goal-style", "line",
                 "--out", str(tmp_path / "o")]) == 2


def test_seed_reaching_training_scenes_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["eval", "--policy", "expert", "--seed", "-5", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--seed -5" in err[0] and "sim record" in err[0]
    assert not (tmp_path / "o").exists()


def test_readout_options_are_part_of_the_result_and_checked(small: list[str], reference: Path, tmp_path: Path,
                                                             capsys: pytest.CaptureFixture) -> None:
    """The defaults keep the identity runs had before the options existed (they resume); other
    settings are another result."""
    from sketchify.eval.config import EvalConfig

    assert "readout" not in EvalConfig(policy="expert").identity()
    assert EvalConfig(policy="expert", readout="mean").digest() != EvalConfig(policy="expert").digest()
    out = tmp_path / "m"
    assert main(["eval", *small, "--no-baselines", "--readout", "mean", "--ensemble-decay", "0.2",
                 "--out", str(out)]) == 0
    assert _metrics(out)["config"]["readout"] == "mean" and _metrics(out)["config"]["ensemble_decay"] == 0.2
    capsys.readouterr()
    assert main(["eval", *small, "--ensemble-decay", "-1", "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--ensemble-decay -1" in err[0]
