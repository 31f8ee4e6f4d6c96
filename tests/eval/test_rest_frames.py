"""Best-frame RMSE counts only frames where the moved objects rest released (docs/eval.md)."""

from __future__ import annotations

import numpy as np
import pytest

from sketchify.eval import metrics as m
from sketchify.eval.agents import GRIPPER, ExpertAgent
from sketchify.eval.rollout import run_episode


class NeverReleases(ExpertAgent):
    """The expert, except that once it holds something the gripper stays closed: the object is
    carried to the goal spot, lowered onto it still held, then lifted away with the hand."""

    def __init__(self, rng: np.random.Generator) -> None:
        super().__init__(rng)
        self.holding = False

    def reset(self, goal, scenario, world) -> None:
        super().reset(goal, scenario, world)
        self.world = world

    def act(self, observation):
        a = self._expert.act()
        self.holding = self.holding or self.world.held() is not None
        if self.holding:
            a[GRIPPER] = 1.0
        return a


@pytest.fixture(scope="module")
def move_near():
    from sketchify.sim.scenarios import make_scenario

    return make_scenario("move_near", "plain", 0, 64, styles=())


def test_an_object_held_over_the_goal_does_not_score_zero(move_near) -> None:
    out = run_episode(move_near, NeverReleases(np.random.default_rng(0)), move_near.goal_image, 100,
                      keep_frames=False)
    trace, rest = np.array(out.trace), np.array(out.rest)
    assert trace.min() < 1.5  # held on the spot: the old minimum over every frame was ~0
    assert not rest[trace < 3.0].any()  # ... but in none of those frames was it released
    assert out.metrics["rmse_px"] > 5.0 and rest[out.metrics["best_frame"]]
    assert not out.metrics["success"]


def test_the_expert_still_scores_about_zero(move_near) -> None:
    out = run_episode(move_near, ExpertAgent(np.random.default_rng(0)), move_near.goal_image, 100,
                      keep_frames=False)
    assert out.metrics["success"] and out.metrics["rmse_px"] < 1.0
    assert out.rest[0] and out.rest[-1]  # the settled start and end rest
    assert not all(out.rest)  # carried frames do not


def test_best_frame_and_came_back_use_rest_frames() -> None:
    assert m.best_frame([9.0, 0.1, 4.0, 6.0], [True, False, True, True]) == 2
    assert m.best_frame([9.0, 0.1], [False, False]) == 0  # the start is always a candidate
    # carried through the goal (not at rest), away, then set down on it: no retry
    assert not m.came_back([20, 2, 20, 2], 64, [True, False, True, True])
    assert m.came_back([20, 2, 20, 2], 64, [True, True, True, True])
