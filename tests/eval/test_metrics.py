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


def _ep(policy: str, scenario: str, success: bool, rmse: float | None, style: str = "line",
        suite: str = "h3", error: str | None = None) -> dict:
    return {"suite": suite, "policy": policy, "skill": "move_near", "variant": "distractors_after",
            "scenario": scenario, "goal_style": style, "success": success, "rmse_px": rmse,
            "final_rmse_px": rmse, "excessive_retry": None if error else False,
            "right_object": None if error else success, "steps": 3, "error": error}


def test_paired_comparison_pairs_by_scenario_and_says_the_ordering() -> None:
    from sketchify.eval.comparisons import comparisons

    eps = [_ep("sketch", f"s{i}", True, 2.0 + i % 2) for i in range(20)]
    eps += [_ep("image", f"s{i}", i % 4 == 0, 9.0 + i % 3, style="image") for i in range(20)]
    eps.append(_ep("image", "only-image", True, 0.0, style="image"))  # unpaired: left out
    rows = {r["metric"]: r for r in comparisons(eps, seed=0)}
    assert set(rows) == {"success", "final_rmse_px", "rmse_px", "right_object", "excessive_retry"}
    r = rows["rmse_px"]
    assert r["n"] == 20 and r["a"] == "sketch" and r["b"] == "image"
    assert r["diff_mean"] == round(r["a_mean"] - r["b_mean"], 4) < 0
    assert r["diff_ci95"][1] < 0 and r["verdict"] == "sketch < image (interval excludes 0)"
    assert r["better"] == "a"
    assert rows["success"]["verdict"] == "sketch > image (interval excludes 0)"
    assert rows["excessive_retry"]["verdict"] == "sketch = image (interval includes 0)"
    assert comparisons(eps, seed=0) == comparisons(eps, seed=0)


def test_paired_interval_is_narrower_than_unpaired_when_scenes_vary() -> None:
    """Pairing removes the scene-to-scene spread both policies share."""
    rng = np.random.default_rng(0)
    scene = rng.uniform(0, 20, 40)
    a, b = scene + 1.0 + rng.normal(0, 0.3, 40), scene + rng.normal(0, 0.3, 40)
    diff, (lo, hi) = m.paired_difference(a, b, np.random.default_rng(1))
    assert 0.7 < diff < 1.3 and 0 < lo < hi
    ca, cb = m.bootstrap_ci(a, np.random.default_rng(2)), m.bootstrap_ci(b, np.random.default_rng(3))
    assert hi - lo < 0.25 * (ca[1] - ca[0] + cb[1] - cb[0])


def test_h2_compares_each_sketch_type_with_line() -> None:
    from sketchify.eval.comparisons import comparisons

    eps = [_ep("sketch", f"s{i}", i < 8, 3.0, style=st, suite="h2")
           for st in ("line", "freehand", "color") for i in range(10)]
    pairs = {(r["a"], r["b"]) for r in comparisons(eps, seed=0)}
    assert pairs == {("sketch (freehand)", "sketch (line)"), ("sketch (color)", "sketch (line)")}


def test_error_episodes_fail_and_drop_from_rmse_pairs() -> None:
    eps_a = [_ep("sketch", "s0", True, 1.0), _ep("sketch", "s1", False, None, error="boom")]
    eps_b = [_ep("image", "s0", False, 5.0, "image"), _ep("image", "s1", True, 4.0, "image")]
    assert m.compare(eps_a, eps_b, "rmse_px", 0, "x")["n"] == 1
    s = m.compare(eps_a, eps_b, "success", 0, "x")
    assert s["n"] == 2 and s["a_mean"] == 0.5 and s["b_mean"] == 0.5
    rows = m.summarize(eps_a, seed=0)
    assert rows[0]["right_object_ci95"] == [1.0, 1.0] and rows[0]["excessive_retry_ci95"] == [0.0, 0.0]
