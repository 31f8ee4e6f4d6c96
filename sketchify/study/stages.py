"""The study's stages, each one ``sketchify`` command line, run in order and skipped when done.

``OUT/stages/<stage>.json`` is written when a stage finishes: its command, the keys of the
stages it read from, the exit code and wall time. A stage whose marker holds the same key is
skipped. A stage without a marker was killed (or never ran): it runs again and picks up what it
had written through the command's own resume (relabel ``--resume``, train-policy ``--resume``,
eval ``--resume``; sim record is deterministic per seed and simply records again). A stage whose
marker holds another key (the recipe, the size or an upstream stage changed) starts afresh:
its output folder is removed first, so nothing made from other inputs is mixed in.
"""

from __future__ import annotations

import hashlib
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sketchify.atomic import atomic_write_bytes
from sketchify.study.config import StudyConfig
from sketchify.study.errors import StudyError
from sketchify.study.recipe import GOALS

# Exit codes a stage may finish with: 3 = finished, some inputs failed (failures are listed in
# the stage's own output: dropped demonstrations, failed episodes; eval counts them as failures).
OK_CODES = (0, 3)
REPO = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Stage:
    name: str
    argv: tuple[str, ...]  # the sketchify command line, without --resume
    output: Path  # the folder the stage writes
    after: tuple[str, ...] = ()  # stages whose output it reads
    resume_flag: bool = False  # the command takes --resume to finish a killed run
    ranks: int = 1  # > 1: torchrun with this many processes (train-policy on CPU)
    suites: tuple[str, ...] = ()  # an eval run: the hypotheses it holds


@dataclass(frozen=True)
class Layout:
    out: Path

    @property
    def demos(self) -> Path:
        return self.out / "demos"

    @property
    def shards(self) -> Path:
        return self.out / "shards"

    def policy_dir(self, goal: str) -> Path:
        return self.out / "policies" / goal

    def policy(self, goal: str) -> Path:
        return self.policy_dir(goal) / "policy.safetensors"

    def eval_dir(self, suite: str) -> Path:
        return self.out / "eval" / suite

    def marker(self, stage: str) -> Path:
        return self.out / "stages" / f"{stage}.json"


def _pipeline(cfg: StudyConfig) -> str:
    path = Path(cfg.size.recipe.pipeline)
    if not path.is_absolute():
        path = REPO / path
    if not path.is_file():
        raise StudyError(f"{path}: the recipe's relabel pipeline does not exist")
    return str(path)


def plan_stages(cfg: StudyConfig) -> list[Stage]:
    """record -> relabel -> three policies -> one eval run per hypothesis."""
    lay, r, size, w = Layout(Path(cfg.out)), cfg.size.recipe, cfg.size, str(cfg.workers)
    t_args = ("--translator", cfg.translator) if cfg.translator else ()
    stages = [
        Stage("record", tuple(r.record_argv(str(lay.demos), cfg.workers)), lay.demos),
        Stage("relabel", (*r.relabel_argv(str(lay.demos), str(lay.shards), _pipeline(cfg), cfg.workers),
                          *t_args), lay.shards, ("record",), resume_flag=True),
    ]
    stages += [Stage(f"train-{g}", tuple(r.train_argv(str(lay.shards), str(lay.policy_dir(g)), g)),
                     lay.policy_dir(g), ("relabel",), resume_flag=True, ranks=r.ranks if r.device == "cpu" else 1)
               for g in GOALS]

    def run_eval(suites: tuple[str, ...], goals: tuple[str, ...], skills: tuple[str, ...], n: int,
                 *extra: str) -> Stage:
        name = "-".join(suites)
        argv = ["eval", "--policy", str(lay.policy(goals[0]))]
        if goals[1:]:
            argv += ["--baseline-policy", *(str(lay.policy(g)) for g in goals[1:])]
        argv += ["--suite", ",".join(suites), "--skills", ",".join(skills), "--episodes", str(n),
                 "--workers", w, "--seed", str(cfg.eval_seed), "--max-steps", str(size.max_steps),
                 *t_args, *extra, "--out", str(lay.eval_dir(name))]
        return Stage(f"eval-{name}", tuple(argv), lay.eval_dir(name), tuple(f"train-{g}" for g in goals),
                     resume_flag=True, suites=suites)

    # The baselines (expert, noop, random: the ceiling and the floors) run in H1 only. H2-H4 are
    # paired comparisons between policies on the same scenes, and in H3 and H4 the baselines were
    # 900 of 1560 episodes (12 of the default study's 98 minutes) that no verdict reads. One eval
    # run holds H3 and H4 (its workers and their start-up shared; each checkpoint runs only in its
    # modality's suites).
    stages.append(run_eval(("h1",), GOALS, size.h1_skills, size.h1))
    if size.h3 == size.h4:
        stages.append(run_eval(("h3", "h4"), GOALS, ("move_near",), size.h3, "--no-baselines"))
    else:
        stages += [run_eval(("h3",), ("sketch", "image"), ("move_near",), size.h3, "--no-baselines"),
                   run_eval(("h4",), ("sketch", "language"), ("move_near",), size.h4, "--no-baselines")]
    h2_extra = ("--no-baselines", *(("--goal-style", cfg.annotate) if cfg.annotate else ()))
    stages.append(run_eval(("h2",), ("sketch",), size.h2_skills, size.h2, *h2_extra))
    return stages


def eval_runs(stages: list[Stage]) -> dict[str, Path]:
    """suite -> the output folder of the eval run that holds it."""
    return {suite: st.output for st in stages for suite in st.suites}


def stage_key(stage: Stage, keys: dict[str, str]) -> str:
    blob = json.dumps([stage.name, list(stage.argv), stage.ranks, [keys[a] for a in stage.after]])
    return hashlib.sha256(blob.encode()).hexdigest()


def _command(stage: Stage, resume: bool) -> list[str]:
    argv = [*stage.argv, *(["--resume"] if resume else [])]
    if stage.ranks > 1:
        return [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node",
                str(stage.ranks), "-m", "sketchify", *argv]
    return [sys.executable, "-m", "sketchify", *argv]


def _children_cpu_s() -> float:
    """CPU seconds (user + system) of the finished child processes so far: with the machine shared,
    a stage's CPU time says more about its cost than its wall time."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _term_with_parent() -> None:
    """In the stage's process: SIGTERM it when the study dies (even by kill -9), so that a killed
    study leaves no training or eval running beside the one its rerun starts. torchrun and eval
    end their own workers on it."""
    import ctypes

    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:  # not Linux: the stage outlives a killed study
        return


def _read_marker(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def run_stages(cfg: StudyConfig, log: Callable[[str], None] = print) -> list[dict[str, Any]]:
    """Run (or skip) every stage; returns their markers in order. A stage that fails stops the
    study with a one-line error naming it and its log."""
    lay = Layout(Path(cfg.out))
    stages = plan_stages(cfg)
    keys: dict[str, str] = {}
    records = []
    t0 = time.perf_counter()
    for k, stage in enumerate(stages, 1):
        key = keys[stage.name] = stage_key(stage, keys)
        marker = _read_marker(lay.marker(stage.name))
        head = f"== study {k}/{len(stages)} {stage.name}"
        if marker is not None and marker.get("key") == key:
            log(f"{head}: done before ({marker['wall_s']:.0f} s), skipped")
            records.append({**marker, "skipped": True})
            continue
        stale = marker is not None  # finished once, from other inputs: start afresh
        if stale and stage.output.exists():
            shutil.rmtree(stage.output)
        resume = stage.resume_flag and not stale and stage.output.exists()
        log(f"{head}{' (resuming)' if resume else ''} ({time.perf_counter() - t0:.0f} s so far)")
        records.append(_run(stage, key, resume, lay))
    return records


def _run(stage: Stage, key: str, resume: bool, lay: Layout) -> dict[str, Any]:
    logs = lay.out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    log_path = logs / f"{stage.name}.log"
    env = {**os.environ, "OMP_NUM_THREADS": "1"} if stage.ranks > 1 else None
    t, cpu = time.perf_counter(), _children_cpu_s()
    with log_path.open("ab") as log:
        # The stage's own output goes to its log, so that a failure can be read there.
        rc = subprocess.run(_command(stage, resume), stdout=log, stderr=subprocess.STDOUT, env=env,
                            check=False, preexec_fn=_term_with_parent).returncode
    wall, cpu = time.perf_counter() - t, _children_cpu_s() - cpu
    if rc not in OK_CODES:
        tail = log_path.read_text(errors="replace").strip().splitlines()[-1:] or ["(no output)"]
        raise StudyError(f"stage {stage.name} failed (exit {rc}; log {log_path}): {tail[0][:300]}")
    record = {"stage": stage.name, "key": key, "command": list(stage.argv), "ranks": stage.ranks,
              "rc": rc, "wall_s": round(wall, 1), "cpu_s": round(cpu, 1), "resumed": resume,
              "log": str(log_path)}
    path = lay.marker(stage.name)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, (json.dumps(record, indent=1) + "\n").encode())
    return {**record, "skipped": False}
