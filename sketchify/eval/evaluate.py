"""The evaluation run: policies resolved, episodes planned, units run in workers, results assembled.

Each episode's result is written atomically to ``OUT/episodes/<key>.json`` with a digest of
everything that made it, so ``--resume`` after ``kill -9`` reuses exactly the finished ones.
``metrics.json`` is assembled in plan order from those files: it holds no times and does not
depend on the number of workers (each worker runs torch with the same thread count; every
random draw is seeded from the run seed and the episode's name). Wall times go to ``run.json``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sketchify.atomic import atomic_write_bytes
from sketchify.errors import UsageError
from sketchify.eval.agents import AGENTS, CheckpointAgent, load_checkpoint_policy
from sketchify.eval.config import EvalConfig, PolicySpec
from sketchify.eval.errors import EvalError
from sketchify.eval.suites import EpisodeSpec, Unit, plan

VERSION = 1
log = logging.getLogger("sketchify")
T_STYLES = ("line", "color")  # goal styles that need the translator
_STATE: dict[str, Any] = {}  # per process: config, policies, loaded checkpoints, translator


@dataclass(frozen=True)
class Outcome:
    metrics: dict[str, Any]
    failed: int  # episodes with an error
    out: Path


# -- policies ----------------------------------------------------------------------------------
def _sha256(path: str) -> str:
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError as err:
        raise EvalError(f"{path}: cannot read the checkpoint: {err.strerror}") from err


def _checkpoint_spec(path: str, threads: int, taken: set[str]) -> PolicySpec:
    if not Path(path).exists():
        raise UsageError(f"{path}: no such checkpoint, nor a baseline ({', '.join(AGENTS)})")
    policy = load_checkpoint_policy(path, threads)  # validates: a bad file is a one-line error
    label = policy.goal_modality
    if label in taken:
        label += "-2"
    return PolicySpec(label, "checkpoint", str(path), policy.goal_modality, _sha256(path))


def resolve_policies(cfg: EvalConfig) -> list[PolicySpec]:
    """The main policy first, then ``--baseline-policy``, then the baselines (once each)."""
    specs: list[PolicySpec] = []
    if cfg.policy in AGENTS:
        specs.append(PolicySpec(cfg.policy, cfg.policy))
    else:
        specs.append(_checkpoint_spec(cfg.policy, cfg.threads, set()))
    for path in cfg.baseline_policies:
        if path in AGENTS:
            raise UsageError("--baseline-policy takes checkpoints (the baselines run anyway)")
        specs.append(_checkpoint_spec(path, cfg.threads, {s.label for s in specs}))
    if cfg.baselines and specs[0].kind == "checkpoint":
        specs += [PolicySpec(k, k) for k in ("expert", "noop", "random")]
    return specs


def trained_frame_size(path: str) -> int | None:
    """The frame side of the shards a checkpoint was trained on (``train-policy`` records it as
    ``frame_size: [H, W]``); None for checkpoints made before it did."""
    from sketchify.policy.checkpoint import load_policy_checkpoint

    size = load_policy_checkpoint(path).data.get("frame_size")
    if size is None:
        return None
    h, w = (int(v) for v in size)
    if h != w:
        raise EvalError(f"{path}: trained on {h}x{w} frames; the simulator's camera renders "
                        "square frames")
    return h


def frame_size(cfg: EvalConfig, policies: list[PolicySpec]) -> int:
    """The camera frame side to render: ``--image-size``, else the size the checkpoints were
    trained on (they must agree), else DEFAULT_IMAGE_SIZE. A policy fed frames of another size
    than its shards' still runs (it crops and resizes) but sees objects at another scale, which
    looks like a weak policy: ``--image-size`` that differs is warned about."""
    from sketchify.eval.config import DEFAULT_IMAGE_SIZE

    trained = {p.path: trained_frame_size(p.path) for p in policies if p.kind == "checkpoint"}
    known = {path: n for path, n in trained.items() if n is not None}
    if cfg.image_size is not None:
        for path, n in known.items():
            if n != cfg.image_size:
                log.warning(f"--image-size {cfg.image_size}: {path} was trained on {n}x{n} frames")
        return cfg.image_size
    sizes = sorted(set(known.values()))
    if len(sizes) > 1:
        shown = ", ".join(f"{path} {n}x{n}" for path, n in known.items())
        raise UsageError(f"the checkpoints were trained on different frame sizes ({shown}): "
                         "give --image-size")
    return sizes[0] if sizes else DEFAULT_IMAGE_SIZE


# -- the worker side ---------------------------------------------------------------------------
def _init_worker(cfg: EvalConfig, policies: list[PolicySpec], out: str, t_sha: str | None,
                 child: bool = True) -> None:
    import torch

    if child:
        _die_with_parent()
    torch.set_num_threads(cfg.threads)
    _STATE.update(cfg=cfg, policies={p.label: p for p in policies}, out=Path(out), loaded={},
                  t_sha=t_sha)


def _die_with_parent() -> None:
    """A worker ends when the main process is killed (so kill -9 leaves nothing running)."""
    if not os.path.exists("/proc/self"):
        return
    import ctypes
    import signal

    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except OSError:
        return


def _agent(spec: PolicySpec, episode: EpisodeSpec) -> Any:
    from sketchify.eval.goals import style_rng

    if spec.kind != "checkpoint":
        return AGENTS[spec.kind](style_rng(_STATE["cfg"].seed, episode.key, "agent"))
    loaded = _STATE["loaded"]
    if spec.label not in loaded:
        cfg = _STATE["cfg"]
        loaded[spec.label] = load_checkpoint_policy(spec.path, cfg.threads, cfg.readout, cfg.ensemble_decay)
    return CheckpointAgent(loaded[spec.label])


def _translate(image: Any) -> Any:
    t = _STATE.get("translator")
    if t is None:
        from sketchify.translate import Translator

        cfg = _STATE["cfg"]
        t = _STATE["translator"] = Translator.load(cfg.translator, num_threads=cfg.threads)
    return t.translate([image])[0]


def run_unit(unit: Unit) -> list[dict[str, Any]]:
    """Make the unit's scenario, run its episodes, write each result file; return the results."""
    from sketchify.sim.scenarios import make_scenario

    cfg: EvalConfig = _STATE["cfg"]
    t0 = time.perf_counter()
    try:
        scenario = make_scenario(unit.skill, unit.variant, unit.seed, cfg.image_size, styles=())
        error = None
    except Exception as err:
        scenario, error = None, f"scenario: {type(err).__name__}: {err}"
    made_s = time.perf_counter() - t0
    results = []
    for spec in unit.episodes:
        t1 = time.perf_counter()
        episode = _episode(spec, scenario) if scenario is not None else _failed(spec, error)
        result = {"key": spec.key, "identity": _identity(spec), "episode": episode,
                  "wall_s": round(time.perf_counter() - t1 + made_s / len(unit.episodes), 3)}
        _write_json(_STATE["out"] / "episodes" / f"{spec.key}.json", result)
        results.append(result)
    return results


def _episode(spec: EpisodeSpec, scenario: Any) -> dict[str, Any]:
    from sketchify.eval.goals import make_goal
    from sketchify.eval.rollout import run_episode, step_limit
    from sketchify.eval.strips import write_strip

    cfg: EvalConfig = _STATE["cfg"]
    try:
        agent = _agent(_STATE["policies"][spec.policy], spec)
        if spec.goal_style == "none":
            goal: Any = scenario.goal_image
        else:
            view, size = _goal_view(agent)
            goal = make_goal(spec.goal_style, scenario, cfg.seed, _translate, cfg.goal_dir, view, size)
        rollout = run_episode(scenario, agent, goal, step_limit(scenario.expert_steps, cfg.max_steps),
                              keep_frames=cfg.strips)
    except Exception as err:  # one failed episode; the others go on
        return _failed(spec, f"{type(err).__name__}: {err}")
    if cfg.strips:
        write_strip(_STATE["out"] / "strips" / f"{spec.key}.png", spec, scenario, goal, rollout)
    return {**_head(spec), **rollout.metrics, "error": None}


def _goal_view(agent: Any) -> tuple[tuple[float, float, float] | None, int]:
    """The square of the frame a trained policy's goals show, and at how many pixels (what its
    shards' goals were: relabel's [goal] view and size); (None, 0) for the whole frame."""
    policy = getattr(agent, "policy", None)
    if policy is None or tuple(policy.cfg.goal_view) == (0.0, 0.0, 1.0):
        return None, 0
    return tuple(policy.cfg.goal_view), int(policy.info.get("data", {}).get("goal_size", 0))


def _head(spec: EpisodeSpec) -> dict[str, Any]:
    return {"suite": spec.suite, "policy": spec.policy, "skill": spec.skill,
            "scenario": spec.scenario_id, "variant": spec.variant, "goal_style": spec.goal_style}


def _failed(spec: EpisodeSpec, reason: str | None) -> dict[str, Any]:
    return {**_head(spec), "success": False, "rmse_px": None, "final_rmse_px": None,
            "best_frame": None, "excessive_retry": None, "right_object": None, "steps": None,
            "error": reason}


def _identity(spec: EpisodeSpec) -> str:
    cfg: EvalConfig = _STATE["cfg"]
    policy = _STATE["policies"][spec.policy]
    blob = json.dumps([cfg.identity(), spec.key, policy.to_dict(), _STATE.get("t_sha")], sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def _write_json(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, (json.dumps(obj, indent=1) + "\n").encode())


# -- the main side -----------------------------------------------------------------------------
def _translator_sha(cfg: EvalConfig, episodes: list[EpisodeSpec]) -> str | None:
    if not any(e.goal_style in T_STYLES for e in episodes):
        return None
    from sketchify.translate import Translator

    return Translator.load(cfg.translator, num_threads=cfg.threads).sha256


def _reusable(cfg: EvalConfig, out: Path, episodes: list[EpisodeSpec]) -> dict[str, dict]:
    """Finished results from an earlier run of the same config (``--resume``)."""
    done = {}
    for spec in episodes:
        path = out / "episodes" / f"{spec.key}.json"
        try:
            result = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if result.get("identity") == _identity(spec):
            done[spec.key] = result
    return done


def _run_units(cfg: EvalConfig, policies: list[PolicySpec], out: Path, units: list[Unit],
               t_sha: str | None, on_done: Callable[[int], None]) -> list[dict]:
    results: list[dict] = []
    if cfg.workers == 1 or len(units) <= 1:
        for unit in units:
            results += run_unit(unit)
            on_done(len(unit.episodes))
        return results
    import multiprocessing as mp
    from concurrent.futures.process import BrokenProcessPool

    from sketchify.pools import finished, submit_all, worker_pool

    # A worker that dies (killed, out of memory) fails the run (sketchify/pools.py); the
    # episodes written so far are kept for --resume.
    with worker_pool(min(cfg.workers, len(units)), mp.get_context("spawn"),
                     initializer=_init_worker, initargs=(cfg, policies, str(out), t_sha)) as pool:
        try:
            for future in finished(pool, submit_all(pool, run_unit, [(unit,) for unit in units])):
                unit_results = future.result()
                results += unit_results
                on_done(len(unit_results))
        except BrokenProcessPool:
            raise EvalError("an eval worker process died (killed, or out of memory?); "
                            "rerun with --resume") from None
    return results


@dataclass(frozen=True)
class Prepared:
    """A validated run: its policies, episodes (report order) and units of work."""

    cfg: EvalConfig
    policies: list[PolicySpec]
    episodes: list[EpisodeSpec]
    units: list[Unit]
    t_sha: str | None  # the translator's, when a goal style needs it


def prepare(cfg: EvalConfig) -> Prepared:
    """Everything that can fail on bad input, before any simulation: checkpoints loaded and
    checked, the frame size resolved, styles against modalities, suites against the policies
    and scenario variants."""
    policies = resolve_policies(cfg)
    cfg = dataclasses.replace(cfg, image_size=frame_size(cfg, policies))
    episodes, units = plan(cfg, policies)
    return Prepared(cfg, policies, episodes, units, _translator_sha(cfg, episodes))


def evaluate(cfg: EvalConfig, out: Path, resume: bool = False, progress: Any = None,
             prepared: Prepared | None = None) -> Outcome:
    """Run the evaluation ``cfg`` into ``out``; ``progress``: a tqdm-like bar or None."""
    from sketchify.eval.report import write_outputs

    t0 = time.perf_counter()
    pre = prepared or prepare(cfg)
    cfg = pre.cfg  # with the frame size resolved
    policies, episodes, t_sha = pre.policies, pre.episodes, pre.t_sha
    out.mkdir(parents=True, exist_ok=True)
    _init_worker(cfg, policies, str(out), t_sha, child=False)
    done = _reusable(cfg, out, episodes) if resume else {}
    todo = [Unit(u.skill, u.variant, u.seed, tuple(e for e in u.episodes if e.key not in done))
            for u in pre.units]
    todo = [u for u in todo if u.episodes]
    if progress is not None:
        progress.reset(total=len(episodes))
        progress.update(len(episodes) - sum(len(u.episodes) for u in todo))
    step = progress.update if progress is not None else (lambda n: None)
    fresh = _run_units(cfg, policies, out, todo, t_sha, step)
    by_key = {**done, **{r["key"]: r for r in fresh}}
    ordered = [by_key[e.key] for e in episodes]
    metrics = _metrics(cfg, policies, t_sha, [r["episode"] for r in ordered])
    _write_json(out / "metrics.json", metrics)
    run = {"wall_s": round(time.perf_counter() - t0, 3), "workers": cfg.workers,
           "resumed_episodes": len(done), "cpu": _cpu(), "python": platform.python_version(),
           "episode_wall_s": {e.key: r["wall_s"] for e, r in zip(episodes, ordered, strict=True)}}
    write_outputs(out, metrics, run)
    _write_json(out / "run.json", run)
    failed = sum(e["error"] is not None for e in metrics["episodes"])
    return Outcome(metrics, failed, out)


def _metrics(cfg: EvalConfig, policies: list[PolicySpec], t_sha: str | None,
             episodes: list[dict]) -> dict[str, Any]:
    from sketchify.eval.comparisons import comparisons
    from sketchify.eval.metrics import summarize

    main = policies[0]
    suite = cfg.suites[0] if len(cfg.suites) == 1 else ("all" if len(cfg.suites) == 4 else ",".join(cfg.suites))
    return {
        "version": VERSION, "suite": suite, "seed": cfg.seed,
        "policy": {"kind": main.kind, "path": main.path, "goal": main.goal},
        "policies": [p.to_dict() for p in policies],
        "image_size": cfg.image_size,
        "translator": None if t_sha is None else {"path": cfg.translator, "sha256": t_sha},
        "config": cfg.identity(),
        "episodes": episodes,
        "summary": summarize(episodes, cfg.seed),
        "comparisons": comparisons(episodes, cfg.seed),
    }


def _cpu() -> str:
    from sketchify.hardware import cpu_model

    return f"{cpu_model()} x {os.cpu_count()}"
