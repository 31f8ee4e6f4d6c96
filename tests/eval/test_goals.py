"""Goal styles: relabel's own line / colour / Sobel, the new free-hand style, sketch folders."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from sketchify.eval.errors import EvalError
from sketchify.eval.goals import make_goal


@pytest.fixture(scope="module")
def scenario():
    from sketchify.sim.scenarios import make_scenario

    return make_scenario("knock_over", "plain", 1, 64, styles=())


def _no_translator(image: np.ndarray) -> np.ndarray:
    raise AssertionError("this style must not call T")


def test_line_color_sobel_are_what_relabel_makes(scenario) -> None:
    from sketchify.goals.augment import goal_variants
    from sketchify.translate import Translator

    t = Translator.load(None, num_threads=1)
    sketch = t.translate([scenario.goal_image])[0]
    want = goal_variants(scenario.goal_image, sketch)
    for style in ("line", "color", "sobel"):
        got = make_goal(style, scenario, 0, lambda im: t.translate([im])[0])
        assert got.dtype == np.uint8 and got.shape == (64, 64, 3)
        np.testing.assert_array_equal(got, want[style])
    assert make_goal("language", scenario, 0, _no_translator) == scenario.instruction
    np.testing.assert_array_equal(make_goal("image", scenario, 0, _no_translator), scenario.goal_image)


def test_freehand_is_seeded_and_unlike_a_clean_drawing(scenario) -> None:
    a = make_goal("freehand", scenario, 0, _no_translator)
    b = make_goal("freehand", scenario, 0, _no_translator)
    c = make_goal("freehand", scenario, 1, _no_translator)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (64, 64, 3) and (a < 128).any() and (a == 255).mean() > 0.5  # strokes on paper
    assert (a != c).any()  # another seed, another hand


def test_sketch_folder_by_scenario_name(scenario, tmp_path: Path) -> None:
    (tmp_path / "sketches").mkdir()
    with pytest.raises(EvalError, match=f"no sketch for scenario {scenario.id}"):
        make_goal("dir", scenario, 0, _no_translator, tmp_path)
    drawn = np.full((128, 128, 3), 255, np.uint8)
    cv2.line(drawn, (10, 10), (100, 90), (0, 0, 0), 3)
    cv2.imwrite(str(tmp_path / "sketches" / f"{scenario.id}_01.png"), drawn)
    got = make_goal("dir", scenario, 0, _no_translator, tmp_path)
    assert got.shape == (64, 64, 3) and (got < 128).any()


def test_h3_freehand_is_drawn_without_the_distractors() -> None:
    """The free-hand goal of H3 comes from the pre-distractor goal state, as the goal image does."""
    from sketchify.eval.goals import freehand_sketch, render_goal
    from sketchify.sim.scenarios import make_scenario, restore_state
    from sketchify.sim.scene import build_world

    sc = make_scenario("move_near", "distractors_after", 0, 64, styles=())
    assert sc.scene.distractors >= 5
    rgb, seg, _, _ = render_goal(sc)
    with build_world(sc.scene, 64) as world:  # what it was drawn from before: the crowded goal
        restore_state(world, sc.goal)
        crowded, crowded_seg = world.render(segmentation=True)
    shown = np.abs(rgb.astype(int) - sc.goal_image).mean()
    assert shown < 0.5 * np.abs(crowded.astype(int) - sc.goal_image).mean()
    assert len(np.unique(seg)) < len(np.unique(crowded_seg))  # fewer bodies in view
    sketch = freehand_sketch(sc, 0)
    assert sketch.shape == (64, 64, 3) and (sketch < 128).any()


def test_goals_with_a_view_are_made_as_relabel_makes_them(scenario) -> None:
    """A policy whose shards were relabelled with [goal] view gets its goals made from that
    square at that size: T and Sobel on the cut-out, a drawing cut from the whole frame's."""
    from sketchify.goals.augment import goal_variants, view_crop

    view, size = (0.25, 0.25, 0.5), 96
    cut = view_crop(np.array(scenario.goal_image), view, size)
    seen = []

    def translate(image):
        seen.append(image.shape)
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)

    line = make_goal("line", scenario, 0, translate, view=view, size=size)
    assert seen == [(96, 96, 3)]  # T saw the view at the set size
    np.testing.assert_array_equal(line, goal_variants(cut, translate(cut))["line"])
    np.testing.assert_array_equal(make_goal("image", scenario, 0, _no_translator, view=view, size=size), cut)
    np.testing.assert_array_equal(make_goal("sobel", scenario, 0, _no_translator, view=view, size=size),
                                  goal_variants(cut, None)["sobel"])
    free = make_goal("freehand", scenario, 0, _no_translator, view=view, size=size)
    np.testing.assert_array_equal(free, view_crop(make_goal("freehand", scenario, 0, _no_translator), view, size))
