"""One closed-loop episode: a fresh world in the scenario's start state, the agent acting until it
signals terminate (mode >= 0.5; that step's action is not applied, as in the recordings) or the
step limit, then a short settle and the metrics.

Frames: frame 0 is the start, frame k the state after k actions; the last frame (index
``steps``) is taken after the settle, where success is judged. The best-aligned frame is the
lowest RMSE among the frames where the tracked objects rest released (``metrics.at_rest``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sketchify.eval import metrics as m
from sketchify.eval.agents import ACTION_DIM, MODE, Agent
from sketchify.eval.errors import EvalError

MIN_STEPS = 40
SETTLE = 60  # physics substeps after the last action (as the expert rollout before judging)
BLOW_UP_M = 5.0  # an object this far from the robot's base has left the table


@dataclass
class Rollout:
    """What an episode produced: its metrics and what a strip needs."""

    metrics: dict[str, Any]
    frames: dict[int, np.ndarray] = field(default_factory=dict)  # frame index -> uint8 (H, W, 3)
    pixels: list[np.ndarray] = field(default_factory=list)  # (N, 2) tracked pixels per frame
    goal_pixels: np.ndarray | None = None  # (N, 2)
    rest: list[bool] = field(default_factory=list)  # per frame: the tracked points rest released
    trace: list[float] = field(default_factory=list)  # per frame: RMSE px to the goal


def step_limit(expert_steps: int, max_steps: int) -> int:
    from sketchify.sim.skills import MAX_STEPS

    if max_steps > 0:
        return max_steps
    return min(MAX_STEPS, max(2 * expert_steps, MIN_STEPS))


def _check_action(action: Any, t: int) -> np.ndarray:
    a = np.asarray(action, dtype=np.float32)
    if a.shape != (ACTION_DIM,):
        raise EvalError(f"step {t}: the policy returned an action of shape {a.shape}, not ({ACTION_DIM},)")
    if not np.isfinite(a).all():
        raise EvalError(f"step {t}: the policy returned a non-finite action {a.tolist()}")
    return a


def _check_physics(world: Any, t: int) -> None:
    for o in world.objects:
        pos = world.object_pose(o)[0]
        if not np.isfinite(pos).all() or np.abs(pos).max() > BLOW_UP_M:
            raise EvalError(f"step {t}: physics blow-up ({o.item.name} at {np.round(pos, 2).tolist()})")


def run_episode(scenario: Any, agent: Agent, goal: np.ndarray | str, limit: int,
                keep_frames: bool) -> Rollout:
    """Roll ``agent`` out on ``scenario`` toward ``goal``; raises on a fault (the caller records it)."""
    from sketchify.sim.scenarios import capture_state, make_world
    from sketchify.sim.skills import success

    world = make_world(scenario)
    try:
        tracked = m.tracked_points(scenario, world)
        goal_px = world.project(m.positions_in(scenario.goal, world, tracked))
        agent.reset(goal, scenario, world)
        out = Rollout(metrics={}, goal_pixels=goal_px)
        # Agents that do not look are not rendered for: the strip's few frames are re-rendered
        # from captured states at the end (a render is a function of the poses alone).
        states = []
        grasps, held = 0, world.held()
        steps = 0
        for t in range(limit):
            out.pixels.append(world.project(m.positions_now(world, tracked)))
            out.rest.append(m.at_rest(world, tracked))
            obs = None
            if agent.needs_observation:
                obs = out.frames[t] = world.render()[0]
            elif keep_frames:
                states.append(capture_state(world))
            action = _check_action(agent.act(obs), t)
            if action[MODE] >= 0.5:
                break
            world.apply(action)
            steps += 1
            now = world.held()
            grasps += now is not None and now != held
            held = now
            _check_physics(world, t)
        world.settle(SETTLE)
        _check_physics(world, steps)
        _finish(out, world, tracked, keep_frames, steps)
        if keep_frames and not agent.needs_observation:
            states[steps:] = [capture_state(world)]
        trace = out.trace = [m.rmse_px(px, goal_px) for px in out.pixels]
        best = m.best_frame(trace, out.rest)
        moved = m.most_moved(scenario.initial, world)
        targets = {(t.kind, t.key) for t in tracked}
        out.metrics = {
            "success": bool(success(scenario.scene, world)),
            "rmse_px": m.r4(trace[best]), "final_rmse_px": m.r4(trace[-1]), "best_frame": best,
            "rest_frames": int(sum(out.rest)),
            "excessive_retry": bool(grasps > m.EXPERT_GRASPS[scenario.skill]
                                    or m.came_back(trace, scenario.image_size, out.rest)),
            "right_object": moved is not None and moved in targets,
            "steps": steps, "grasps": int(grasps), "step_limit": limit,
            "tracked": [f"{t.kind}:{_name(world, t)}" for t in tracked],
        }
        if keep_frames:
            _render_strip_frames(out, world, states, steps, best)
        return out
    finally:
        world.close()


def _finish(out: Rollout, world: Any, tracked: list, keep_frames: bool, steps: int) -> None:
    """The settled last frame replaces (or adds) frame ``steps``."""
    out.pixels[steps:] = [world.project(m.positions_now(world, tracked))]
    out.rest[steps:] = [m.at_rest(world, tracked)]
    if keep_frames:
        out.frames[steps] = world.render()[0]


def _render_strip_frames(out: Rollout, world: Any, states: list, steps: int, best: int) -> None:
    from sketchify.eval.strips import strip_frames
    from sketchify.sim.scenarios import restore_state

    for t in strip_frames(steps, best):
        if t not in out.frames:
            restore_state(world, states[t])
            out.frames[t] = world.render()[0]


def _name(world: Any, t: m.Tracked) -> str:
    if t.kind == "drawer":
        return f"{t.key} handle"
    o = world.objects[t.key]
    return f"{o.item.name}#{o.instance}"
