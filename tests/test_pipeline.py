from pathlib import Path

import pytest

from sketchify.errors import ConfigError
from sketchify.pipeline import Pipeline, load_pipeline, pipeline_from_dict

PIPELINES = Path(__file__).parent.parent / "pipelines"


@pytest.mark.parametrize("path", sorted(PIPELINES.glob("*.toml")), ids=lambda p: p.name)
def test_shipped_pipelines_load(path):
    assert isinstance(load_pipeline(path), Pipeline)


def test_defaults_equal_default_toml():
    assert load_pipeline(PIPELINES / "default.toml").to_dict() == Pipeline().to_dict()


def test_unknown_key_is_named(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text('[actions]\ntopic = "/a"\ntopc = "/b"\n')
    with pytest.raises(ConfigError, match=r"p.toml: unknown key 'topc' in \[actions\]"):
        load_pipeline(f)


def test_bad_value_is_quoted():
    with pytest.raises(ConfigError, match="align"):
        pipeline_from_dict({"actions": {"align": "sideways"}})
    with pytest.raises(ConfigError, match="split"):
        pipeline_from_dict({"episodes": {"split": "topic"}})


def test_mix_is_normalised_in_fixed_order():
    p = pipeline_from_dict({"goal": {"mix": {"sobel": 1, "line": 3}}})
    assert list(p.goal.mix) == ["line", "sobel"]
    assert p.goal.mix["line"] == pytest.approx(0.75)


def test_recipe_pipeline_maps_sim_recordings_as_sim_toml_does():
    """pipelines/sim-recipe.toml differs from sim.toml in its goal only (mix, no distortion)."""
    sim, recipe = load_pipeline(PIPELINES / "sim.toml"), load_pipeline(PIPELINES / "sim-recipe.toml")
    for section in ("source", "actions", "language", "episodes", "output"):
        assert getattr(recipe, section) == getattr(sim, section), section
    assert recipe.goal.mix["line"] > sim.goal.mix["line"] and "color" not in recipe.goal.mix
    assert recipe.augment.affine_p == recipe.augment.perspective_p == recipe.augment.stroke_p == 0.0
    # The goal is made from the recipe policy's --view (examples/recipe_move_near.sh), at T's size.
    assert recipe.goal.view == (0.28, 0.33, 0.62) and recipe.goal.size == 256 and sim.goal.view is None
