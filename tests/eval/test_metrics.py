"""Metric helpers: camera projection, tracked points, retry rule, bootstrap summaries."""

from __future__ import annotations

import numpy as np
import pytest

from sketchify.eval import metrics as m


@pytest.fixture(scope="module")
def drawer_scenario():
    from sketchify.sim.scenarios import make_scenario

    return make_scenario("open_drawer", "plain", 0, 64, styles=())


def test_projection_hits_the_segmented_object() -> None:
    from sketchify.sim.scenarios import make_scenario
    from sketchify.sim.scene import build_world

    sc = make_scenario("knock_over", "plain", 0, 64, styles=())
    with build_world(sc.scene, 64) as world:
        _, seg = world.render(segmentation=True)
        obj = world.objects[sc.scene.target]
        uv = world.project(world.object_pose(obj)[0][None])[0]
        ys, xs = np.nonzero(seg == obj.uid)
        assert abs(uv[0] - (xs.mean() + 0.5)) < 1.5 and abs(uv[1] - (ys.mean() + 0.5)) < 2.5


def test_drawer_goal_tracks_its_handle(drawer_scenario) -> None:
    from sketchify.sim.scenarios import make_world

    sc = drawer_scenario
    with make_world(sc) as world:
        tracked = m.tracked_points(sc, world)
        assert tracked == [m.Tracked("drawer", sc.scene.drawer)]
        start = world.project(m.positions_now(world, tracked))
        goal = world.project(m.positions_in(sc.goal, world, tracked))
        world.set_drawer(sc.scene.drawer, dict(sc.goal.drawers)[sc.scene.drawer])
        assert m.rmse_px(world.project(m.positions_now(world, tracked)), goal) < 1e-6
        assert m.rmse_px(start, goal) > 2.0  # an open drawer's handle is visibly elsewhere
        assert m.most_moved(sc.initial, world) == ("drawer", sc.scene.drawer)


def test_came_back_needs_reach_leave_and_return() -> None:
    assert not m.came_back([20, 10, 2, 1, 0], 64)  # straight in
    assert not m.came_back([20, 2, 20, 25], 64)  # reached, left, never back
    assert m.came_back([20, 2, 20, 2], 64)
    assert not m.came_back([20, 2, 6, 2], 64)  # a wobble smaller than AWAY is not a retry


def test_summary_counts_errors_as_failures_and_is_seeded() -> None:
    ep = {"suite": "h1", "policy": "noop", "skill": "move_near", "variant": "plain", "goal_style": "none",
          "excessive_retry": False, "right_object": False, "steps": 5, "error": None}
    eps = [{**ep, "success": True, "rmse_px": 1.0, "final_rmse_px": 2.0},
           {**ep, "success": False, "rmse_px": 3.0, "final_rmse_px": 4.0},
           {**ep, "success": False, "rmse_px": None, "final_rmse_px": None, "error": "boom",
            "excessive_retry": None, "right_object": None, "steps": None}]
    rows = m.summarize(eps, seed=0)
    assert len(rows) == 1
    r = rows[0]
    assert (r["n"], r["errors"], r["success_rate"], r["rmse_px_mean"]) == (3, 1, round(1 / 3, 4), 2.0)
    assert r["rmse_px_ci95"][0] >= 1.0 and r["rmse_px_ci95"][1] <= 3.0
    assert m.summarize(eps, seed=0) == rows
    assert 0.0 <= r["success_ci95"][0] <= r["success_rate"] <= r["success_ci95"][1] <= 1.0
