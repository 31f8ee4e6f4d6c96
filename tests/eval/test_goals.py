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
