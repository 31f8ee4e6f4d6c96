"""Per-episode metrics from the simulator's state, and their summaries with bootstrap intervals.

The tracked points are the centroids of what the goal changed: every object whose pose differs
between the scenario's start and goal states (by more than MOVED_M or MOVED_DEG), and the handle
of every drawer whose opening does (by more than MOVED_M). If nothing did, the scene's target (or
its drawer's handle). They are projected through the head camera; RMSE is in pixels of the
camera frame (the image the policy is fed).

The best-aligned frame is chosen only among frames where every tracked object rests released
(``at_rest``): not held, not touching the robot, supported by something and all but still; a
drawer's handle when the hand neither holds nor touches that drawer. Otherwise an object carried
through the goal's pixel, or held on the camera ray short of the spot, would score about 0
without the task being done, and longer episodes would only lower the minimum.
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
REST_SPEED = 0.05  # m/s: faster than this an object is falling, sliding or rolling, not resting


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


def at_rest(world: Any, tracked: list[Tracked]) -> bool:
    """Whether every tracked point rests released (see the module doc) in the world's current
    state: the frames a best-aligned frame may be chosen from."""
    import pybullet as p

    from sketchify.sim.world import DRAWER_JOINT

    c, robot = world.client, world.robot
    held = world.held()
    for t in tracked:
        if t.kind == "drawer":
            link = DRAWER_JOINT[t.key]
            if held == (world.cabinet, link) or p.getContactPoints(
                    bodyA=robot, bodyB=world.cabinet, linkIndexB=link, physicsClientId=c):
                return False
            continue
        uid = world.objects[t.key].uid
        if held is not None and held[0] == uid:
            return False
        contacts = p.getContactPoints(bodyA=uid, physicsClientId=c)
        if not contacts or any(pt[2] == robot for pt in contacts):
            return False  # in the air, or touching the hand (pinched, pushed, lifted)
        if float(np.linalg.norm(p.getBaseVelocity(uid, physicsClientId=c)[0])) > REST_SPEED:
            return False
    return True


def best_frame(trace: Sequence[float], rest: Sequence[bool]) -> int:
    """Index of the lowest RMSE among the frames at rest; frame 0 (the settled start) always is
    a candidate, so a policy that does nothing scores its start distance."""
    candidates = [i for i, ok in enumerate(rest) if ok or i == 0]
    return min(candidates, key=lambda i: (trace[i], i))


def rmse_px(pixels: np.ndarray, goal_pixels: np.ndarray) -> float:
    """Root mean square over the points of their pixel distance to the goal's."""
    return float(np.sqrt(np.mean(np.sum((pixels - goal_pixels) ** 2, axis=1))))


def came_back(trace: Sequence[float], image_size: int, rest: Sequence[bool] | None = None) -> bool:
    """The tracked points got within NEAR of the goal, then more than AWAY beyond that, then
    within NEAR again: the policy undid what it had achieved and redid it. With ``rest`` (per
    frame), "got within" counts only frames at rest: carrying an object through the goal's pixel
    achieves nothing, so it is not undone either."""
    near, away = NEAR_FRAC * image_size, AWAY_FRAC * image_size
    reached = left = False
    for i, r in enumerate(trace):
        settled = rest is None or rest[i]
        if not reached:
            reached = r <= near and settled
        elif not left:
            left = r > near + away
        elif r <= near and settled:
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


def _rate(done: list[dict], key: str, seed: int, name: str) -> tuple[float | None, list[float] | None]:
    values = [1.0 if e[key] else 0.0 for e in done]
    if not values:
        return None, None
    return r4(np.mean(values)), bootstrap_ci(values, group_rng(seed, f"{name}/{key}"))


def summarize(episodes: list[dict], seed: int) -> list[dict]:
    """One row per (suite, policy, skill, variant, goal_style), in first-seen order; every mean
    and rate with its 95% bootstrap interval."""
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
        retry, retry_ci = _rate(done, "excessive_retry", seed, name)
        right, right_ci = _rate(done, "right_object", seed, name)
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
            "excessive_retry_rate": retry, "excessive_retry_ci95": retry_ci,
            "right_object_rate": right, "right_object_ci95": right_ci,
            "steps_mean": r4(np.mean([e["steps"] for e in done])) if done else None,
        })
    return rows


# -- paired comparisons ------------------------------------------------------------------------
# The metrics a comparison reports, and how an episode's value is read. A failed episode (error)
# is a failure for success and has no value for the others; RMSE pairs need both sides' values.
PAIRED_METRICS = ("success", "final_rmse_px", "rmse_px", "right_object", "excessive_retry")


def episode_value(e: dict, metric: str) -> float | None:
    if metric == "success":
        return 1.0 if e["success"] else 0.0
    v = e.get(metric) if e["error"] is None else None
    return None if v is None else float(v)


def paired_difference(a: Sequence[float], b: Sequence[float],
                      rng: np.random.Generator) -> tuple[float, list[float]]:
    """Mean of the per-scenario differences a - b and its 95% percentile bootstrap interval,
    resampling scenarios (both sides together), BOOTSTRAP resamples."""
    d = np.asarray(a, np.float64) - np.asarray(b, np.float64)
    if len(d) == 0:
        raise ValueError("paired_difference: no pairs")
    means = d[rng.integers(0, len(d), (BOOTSTRAP, len(d)))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return r4(d.mean()), [r4(lo), r4(hi)]


def compare(a_eps: list[dict], b_eps: list[dict], metric: str, seed: int, name: str) -> dict | None:
    """The paired comparison of two policies' episodes on ``metric``, matched by scenario id
    (only scenarios both ran, with a value on both sides); None when no pair has values."""
    b_by = {e["scenario"]: e for e in b_eps}
    pairs = []
    for e in a_eps:
        other = b_by.get(e["scenario"])
        if other is None:
            continue
        va, vb = episode_value(e, metric), episode_value(other, metric)
        if va is not None and vb is not None:
            pairs.append((e["scenario"], va, vb))
    if not pairs:
        return None
    a = [p[1] for p in pairs]
    b = [p[2] for p in pairs]
    diff, ci = paired_difference(a, b, group_rng(seed, f"{name}/{metric}/paired"))
    return {"metric": metric, "n": len(pairs), "a_mean": r4(np.mean(a)), "b_mean": r4(np.mean(b)),
            "diff_mean": diff, "diff_ci95": ci, "excludes_zero": bool(ci[0] > 0 or ci[1] < 0)}
