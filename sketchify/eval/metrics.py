"""Per-episode metrics from the simulator's state, and their summaries with bootstrap intervals.

The tracked points are the centroids of what the goal changed: every object whose pose differs
between the scenario's start and goal states (by more than MOVED_M or MOVED_DEG), and the handle
of every drawer whose opening does (by more than MOVED_M). If nothing did, the scene's target (or
its drawer's handle). They are projected through the head camera; RMSE is in pixels of the
camera frame (the image the policy is fed).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

MOVED_M = 0.01
MOVED_DEG = 15.0
# Grasp-release cycles of each skill's scripted plan (one grasp; knock_over pushes).
EXPERT_GRASPS = {"move_near": 1, "knock_over": 0, "place_upright": 1, "open_drawer": 1,
                 "close_drawer": 1, "pick_from_drawer": 1}
# "Moved away from the goal and back": fractions of the image side.
NEAR_FRAC = 0.05
AWAY_FRAC = 0.10
BOOTSTRAP = 1000


@dataclass(frozen=True)
class Tracked:
    """One tracked point: an object (index in the world's objects) or a drawer's handle."""

    kind: str  # "object" | "drawer"
    key: int | str  # object index | drawer name


def _angle_deg(q1: Sequence[float], q2: Sequence[float]) -> float:
    dot = abs(float(np.dot(np.asarray(q1), np.asarray(q2))))
    return math.degrees(2 * math.acos(min(1.0, dot)))


def _object_index(world: Any) -> dict[tuple[str, int], int]:
    return {(o.item.name, o.instance): i for i, o in enumerate(world.objects)}


def tracked_points(scenario: Any, world: Any) -> list[Tracked]:
    """What the goal changed (see the module doc), in a fixed order."""
    index = _object_index(world)
    start = {(o.name, o.instance): o for o in scenario.initial.objects}
    out: list[Tracked] = []
    for g in scenario.goal.objects:
        s = start.get((g.name, g.instance))
        if s is None or (g.name, g.instance) not in index:
            continue
        moved = np.linalg.norm(np.subtract(g.position, s.position)) > MOVED_M
        if moved or _angle_deg(g.orientation, s.orientation) > MOVED_DEG:
            out.append(Tracked("object", index[(g.name, g.instance)]))
    start_drawers = dict(scenario.initial.drawers)
    for name, opening in scenario.goal.drawers:
        if abs(opening - start_drawers[name]) > MOVED_M:
            out.append(Tracked("drawer", name))
    if not out:
        sc = scenario.scene
        out.append(Tracked("object", sc.target) if sc.target is not None else Tracked("drawer", sc.drawer))
    return out


def positions_now(world: Any, tracked: list[Tracked]) -> np.ndarray:
    """(N, 3) world positions of the tracked points in the world's current state."""
    rows = []
    for t in tracked:
        if t.kind == "object":
            rows.append(world.object_pose(world.objects[t.key])[0])
        else:
            rows.append(world.handle_position(t.key))
    return np.asarray(rows, dtype=np.float64)


def positions_in(state: Any, world: Any, tracked: list[Tracked]) -> np.ndarray:
    """(N, 3) world positions of the tracked points in a captured SimState (e.g. the goal)."""
    by_key = {(o.name, o.instance): o for o in state.objects}
    drawers = dict(state.drawers)
    rows = []
    for t in tracked:
        if t.kind == "object":
            o = world.objects[t.key]
            rows.append(by_key[(o.item.name, o.instance)].position)
        else:
            # The handle slides with its drawer along -x: shift today's handle by the difference.
            now = world.drawer_opening(t.key)
            rows.append(world.handle_position(t.key) - np.array([drawers[t.key] - now, 0.0, 0.0]))
    return np.asarray(rows, dtype=np.float64)


def rmse_px(pixels: np.ndarray, goal_pixels: np.ndarray) -> float:
    """Root mean square over the points of their pixel distance to the goal's."""
    return float(np.sqrt(np.mean(np.sum((pixels - goal_pixels) ** 2, axis=1))))


def came_back(trace: Sequence[float], image_size: int) -> bool:
    """The tracked points got within NEAR of the goal, then more than AWAY beyond that, then
    within NEAR again: the policy undid what it had achieved and redid it."""
    near, away = NEAR_FRAC * image_size, AWAY_FRAC * image_size
    reached = left = False
    for r in trace:
        if not reached:
            reached = r <= near
        elif not left:
            left = r > near + away
        elif r <= near:
            return True
    return False


def most_moved(start: Any, world: Any) -> tuple[str, int | str] | None:
    """The object or drawer that moved most from ``start`` (a SimState) to now; None if nothing
    moved more than MOVED_M."""
    best, best_d = None, MOVED_M
    for i, (o, s) in enumerate(zip(world.objects, start.objects, strict=True)):
        d = float(np.linalg.norm(world.object_pose(o)[0] - np.asarray(s.position)))
        if d > best_d:
            best, best_d = ("object", i), d
    for name, opening in start.drawers:
        d = abs(world.drawer_opening(name) - opening)
        if d > best_d:
            best, best_d = ("drawer", name), d
    return best


# -- summaries ---------------------------------------------------------------------------------
def group_rng(seed: int, key: str) -> np.random.Generator:
    h = hashlib.sha256(f"{seed}/{key}".encode()).digest()
    return np.random.default_rng(int.from_bytes(h[:8], "little"))


def bootstrap_ci(values: Sequence[float], rng: np.random.Generator) -> list[float] | None:
    """95% percentile bootstrap interval of the mean (BOOTSTRAP resamples)."""
    v = np.asarray(values, dtype=np.float64)
    if len(v) == 0:
        return None
    means = v[rng.integers(0, len(v), (BOOTSTRAP, len(v)))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return [r4(lo), r4(hi)]


def r4(x: float) -> float:
    return round(float(x), 4)


def summarize(episodes: list[dict], seed: int) -> list[dict]:
    """One row per (suite, policy, skill, variant, goal_style), in first-seen order."""
    groups: dict[tuple, list[dict]] = {}
    for e in episodes:
        groups.setdefault((e["suite"], e["policy"], e["skill"], e["variant"], e["goal_style"]), []).append(e)
    rows = []
    for key, eps in groups.items():
        name = "/".join(key)
        ok = [1.0 if e["success"] else 0.0 for e in eps]
        rmse = [e["rmse_px"] for e in eps if e["rmse_px"] is not None]
        final = [e["final_rmse_px"] for e in eps if e["final_rmse_px"] is not None]
        done = [e for e in eps if e["error"] is None]
        rows.append({
            "suite": key[0], "policy": key[1], "skill": key[2], "variant": key[3], "goal_style": key[4],
            "n": len(eps), "errors": len(eps) - len(done),
            "success_rate": r4(np.mean(ok)),
            "success_ci95": bootstrap_ci(ok, group_rng(seed, name + "/success")),
            "rmse_px_mean": r4(np.mean(rmse)) if rmse else None,
            "rmse_px_median": r4(np.median(rmse)) if rmse else None,
            "rmse_px_ci95": bootstrap_ci(rmse, group_rng(seed, name + "/rmse")),
            "final_rmse_px_mean": r4(np.mean(final)) if final else None,
            "final_rmse_px_ci95": bootstrap_ci(final, group_rng(seed, name + "/final")),
            "excessive_retry_rate": r4(np.mean([e["excessive_retry"] for e in done])) if done else None,
            "right_object_rate": r4(np.mean([e["right_object"] for e in done])) if done else None,
            "steps_mean": r4(np.mean([e["steps"] for e in done])) if done else None,
        })
    return rows
