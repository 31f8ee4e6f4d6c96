"""Offline evaluation on recorded shards (issue 9, item 9): for robots that are not our simulator.

``evaluate_offline(policy, shards)`` feeds every held-out episode's recorded observations, in
order, through ``Policy.reset(goal)`` / ``Policy.act(obs)`` (teacher forcing: the policy sees what
the demonstrator saw, whatever it would have done), with the goal the policy's modality takes:
``sketch.png`` (A's output) for sketch policies, ``goal.jpg`` for image policies, the instruction
for language policies. Per episode:

- ``action_mae``: mean |predicted - recorded| per action dimension, in the action's own units;
- ``token_accuracy``: fraction of action tokens (the policy's own tokenizer) that match;
- the **goal-swap score**: the same observations again, with the goal of another episode (a
  seeded derangement of the evaluated episodes). ``goal_swap_score`` is the mean |a_swap - a|
  over steps and continuous dimensions, each divided by that dimension's standard deviation in
  the evaluated data; ``goal_swap_token_change`` the fraction of action tokens that change.
  A policy that ignores its goal scores exactly 0: it measures directly whether the goal is used.

The summary holds means with 95% bootstrap intervals over episodes, for all episodes and per goal
style (A's pick for sketch policies). Nothing in the result depends on time or the machine's
paths beyond those given, so the same inputs and seed give the same bytes.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from sketchify.eval.errors import EvalError
from sketchify.eval.metrics import bootstrap_ci, group_rng

SUITE = "offline"
DIGITS = 6  # rounding of every float in metrics.json: stable bytes, far below any action's scale


def _r(x: float) -> float:
    return round(float(x), DIGITS)


def _samples(shards: Iterable[Path]) -> Iterator[tuple[Path, Any]]:
    """(shard file, ShardSample) of every episode: relabel output folders (each shard checked
    against its manifest's sha256, as ``open_shards`` does) or single .tar files."""
    from sketchify.shards import ShardError, read_shard, shard_paths

    for path in shards:
        if not path.exists():
            raise EvalError(f"{path}: no such shard directory or file")
        try:
            for tar in shard_paths(path, verify=True):
                for sample in read_shard(tar):
                    yield tar, sample
        except ShardError as err:
            raise EvalError(str(err)) from err


def _goal(sample: Any, modality: str) -> np.ndarray | str:
    if modality == "language":
        text = sample.meta.get("instruction")
        if not text:
            raise EvalError(f"{sample.key}: no instruction for a language policy")
        return str(text)
    return sample.sketch_rgb() if modality == "sketch" else sample.goal_rgb()


def goal_style(sample: Any, modality: str) -> str:
    """What the policy is fed: A's pick (line / color / sobel / image) for sketch policies."""
    if modality != "sketch":
        return modality
    return str((sample.meta.get("goal") or {}).get("kind") or "sketch")


def _rollout(policy: Any, goal: np.ndarray | str, frames: list[Any],
             states: np.ndarray | None = None) -> np.ndarray:
    """Teacher-forced actions (T, A): the recorded frames (and states, for a policy that takes
    them) in order, one ``act`` each."""
    policy.reset(goal)
    if not policy.cfg.state_dim:
        return np.stack([np.asarray(policy.act(f), np.float64) for f in frames])
    if states is None:
        raise EvalError("the policy takes the robot state, and the shard has no state.npy")
    return np.stack([np.asarray(policy.act(f, s), np.float64) for f, s in zip(frames, states, strict=True)])


def derangement(n: int, seed: int) -> list[int] | None:
    """index -> the episode whose goal it is given: a seeded cycle through a random order, so no
    episode keeps its own goal (None when there are fewer than two)."""
    if n < 2:
        return None
    order = np.random.default_rng([seed, 9]).permutation(n)
    other = [0] * n
    for k in range(n):
        other[int(order[k])] = int(order[(k + 1) % n])
    return other


def _check_actions(policy: Any, sample: Any, shard: Path) -> None:
    names = tuple(sample.meta.get("action_names") or ())
    want = tuple(policy.action_tokenizer.names)
    if sample.actions.shape[1] != len(want) or (names and names != want):
        raise EvalError(f"{shard}: sample {sample.key!r} has actions {names or sample.actions.shape[1]}, "
                        f"the policy acts in {want}")


def _reason(err: Exception) -> str:
    text = str(err).splitlines()[0] if str(err) else ""
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


class _Episode:
    """One held-out episode: its sample (frames stay encoded until it is evaluated, so memory
    does not grow with the held-out set), recorded actions and the goal it is fed."""

    def __init__(self, shard: Path, sample: Any, modality: str) -> None:
        self.shard, self.key, self.sample = shard, sample.key, sample
        self.actions = np.asarray(sample.actions, np.float64)  # (T, A)
        self.style = goal_style(sample, modality)
        self.error: str | None = None
        self.goal: np.ndarray | str | None = None
        try:
            self.goal = _goal(sample, modality)
        except Exception as err:  # a goal that does not decode: this episode fails
            self.error = f"{shard}: {self.key}: {_reason(err)}"

    def frames(self, cameras: tuple[str, ...] = ()) -> list[Any]:
        """Each step's frame, or for a policy of several ``cameras`` a dict of their frames."""
        sample = self.sample
        if not cameras:
            return [sample.frame_rgb(t) for t in range(len(sample))]
        missing = [c for c in cameras if c not in sample.views]
        if missing:
            raise EvalError(f"{self.shard}: sample {self.key!r} has no camera {missing[0]}, which the policy sees")
        return [{c: sample.camera_frame_rgb(c, t) for c in cameras} for t in range(len(sample))]


def _load(policy: Any, shards: list[Path], max_episodes: int | None) -> list[_Episode]:
    episodes: list[_Episode] = []
    for shard, sample in _samples(shards):
        if max_episodes is not None and len(episodes) >= max_episodes:
            break
        _check_actions(policy, sample, shard)
        episodes.append(_Episode(shard, sample, policy.goal_modality))
    if not episodes:
        raise EvalError(f"{', '.join(map(str, shards))}: no episodes to evaluate")
    return episodes


def _scores(policy: Any, ep: _Episode, pred: np.ndarray, swap: np.ndarray | None,
            std: np.ndarray) -> dict[str, Any]:
    tok = policy.action_tokenizer
    names = list(tok.names)
    tokens, true_tokens = tok.tokenize(pred), tok.tokenize(ep.actions)
    mae = np.abs(pred - ep.actions).mean(axis=0)  # (A,)
    scaled = ~np.asarray(tok.discrete) & (std > 1e-9)  # continuous dims that vary in the data
    row: dict[str, Any] = {
        "action_mae": {n: _r(v) for n, v in zip(names, mae, strict=True)},
        "action_nmae": _r((mae[scaled] / std[scaled]).mean()) if scaled.any() else None,
        "token_accuracy": _r((tokens == true_tokens).mean()),
        "goal_swap_score": None, "goal_swap_token_change": None,
    }
    if swap is not None:
        change = np.abs(swap - pred)[:, scaled] / std[scaled]
        row["goal_swap_score"] = _r(change.mean()) if scaled.any() else None
        row["goal_swap_token_change"] = _r((tok.tokenize(swap) != tokens).mean())
    return row


def _episode_rows(policy: Any, episodes: list[_Episode], seed: int, progress: Any) -> list[dict]:
    ok = [e for e in episodes if e.error is None]  # those with a goal: the swaps go among them
    data = np.concatenate([e.actions for e in ok]) if ok else np.zeros((1, policy.action_tokenizer.dim))
    std = data.std(axis=0)  # (A,): the goal-swap score's unit per dimension
    other = derangement(len(ok), seed)
    rows = []
    for ep in episodes:
        row: dict[str, Any] = {"suite": SUITE, "scenario": ep.key, "shard": ep.shard.name,
                               "goal_style": ep.style, "steps": len(ep.actions)}
        if ep.error is None:
            try:  # a frame that does not decode, or a policy that raises: the others go on
                frames = ep.frames(policy.cfg.cameras)
                pred = _rollout(policy, ep.goal, frames, ep.sample.state)
                j = None if other is None else other[ok.index(ep)]
                swap = None if j is None else _rollout(policy, ok[j].goal, frames, ep.sample.state)
                row["goal_swap_with"] = None if j is None else ok[j].key
                row |= _scores(policy, ep, pred, swap, std)
            except Exception as err:
                ep.error = f"{ep.shard}: {ep.key}: {_reason(err)}"
        row["error"] = ep.error
        rows.append(row)
        if progress is not None:
            progress.update(1)
    return rows


METRICS = ("action_nmae", "token_accuracy", "goal_swap_score", "goal_swap_token_change")


def _summary_row(style: str, rows: list[dict], names: list[str], seed: int) -> dict[str, Any]:
    done = [r for r in rows if r["error"] is None]
    out: dict[str, Any] = {"suite": SUITE, "skill": "all", "goal_style": style, "n": len(rows),
                           "errors": len(rows) - len(done)}
    for m in METRICS:
        values = [r[m] for r in done if r.get(m) is not None]
        out[f"{m}_mean"] = _r(np.mean(values)) if values else None
        out[f"{m}_ci95"] = bootstrap_ci(values, group_rng(seed, f"offline/{style}/{m}"))
    out["action_mae_mean"] = {n: _r(np.mean([r["action_mae"][n] for r in done])) if done else None
                              for n in names}
    out["action_mae_ci95"] = {n: bootstrap_ci([r["action_mae"][n] for r in done],
                                              group_rng(seed, f"offline/{style}/mae/{n}")) for n in names}
    return out


def summarize_offline(rows: list[dict], names: list[str], seed: int) -> list[dict]:
    """One row for every episode ("all"), then one per goal style when there are several."""
    styles = list(dict.fromkeys(r["goal_style"] for r in rows))
    summary = [_summary_row("all", rows, names, seed)]
    if len(styles) > 1:
        summary += [_summary_row(s, [r for r in rows if r["goal_style"] == s], names, seed) for s in styles]
    return summary


def evaluate_offline(policy_path: Path, shards: list[Path], seed: int = 0, progress: Any = None,
                     max_episodes: int | None = None) -> dict[str, Any]:
    """The whole ``metrics.json`` object (``"suite": "offline"``) of ``policy_path`` on ``shards``."""
    from sketchify.policy import Policy

    if max_episodes is not None and max_episodes < 1:
        raise EvalError(f"max_episodes = {max_episodes}: must be at least 1")
    policy = Policy.load(policy_path)
    episodes = _load(policy, [Path(s) for s in shards], max_episodes)
    if progress is not None and hasattr(progress, "total"):
        progress.total = len(episodes)
        if hasattr(progress, "refresh"):
            progress.refresh()
    rows = _episode_rows(policy, episodes, seed, progress)
    names = list(policy.action_tokenizer.names)
    return {
        "version": 1, "suite": SUITE, "seed": seed,
        "policy": {"kind": "checkpoint", "path": str(policy_path), "goal": policy.goal_modality,
                   "step": policy.info.get("step")},
        "shards": [str(s) for s in shards],
        "action_names": names,
        "episodes": rows,
        "summary": summarize_offline(rows, names, seed),
    }
