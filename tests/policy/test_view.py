"""The policy's ``view``: a fixed square of the camera image, within which RT-1's crop is taken."""

import numpy as np
import pytest

from sketchify.policy import PolicyConfig, PolicyError
from sketchify.policy.preprocess import centre_box, crop_resize, random_box, within


def test_boxes_compose_within_the_view():
    assert within((0.2, 0.1, 0.5), (0.0, 0.0, 1.0)) == (0.2, 0.1, 0.5)
    assert within((0.2, 0.1, 0.5), (0.5, 0.5, 0.5)) == pytest.approx((0.45, 0.35, 0.25))
    assert centre_box(1.0, (0.25, 0.25, 0.5)) == (0.25, 0.25, 0.5)
    rng = np.random.default_rng(0)
    for _ in range(50):  # a random crop never leaves the view
        x0, y0, side = random_box(0.8, rng, (0.2, 0.3, 0.6))
        assert x0 >= 0.2 - 1e-12 and x0 + side <= 0.8 + 1e-12
        assert y0 >= 0.3 - 1e-12 and y0 + side <= 0.9 + 1e-12


def test_the_view_is_what_the_policy_sees():
    image = np.zeros((100, 100, 3), np.uint8)
    image[60:70, 40:50] = 255  # a white square inside the view (x 30..80, y 50..100)
    image[5:15, 5:15] = 255  # and one outside it
    out = crop_resize(image, centre_box(1.0, (0.3, 0.5, 0.5)), 50)
    assert out.sum() == 255 * 3 * 100  # only the first square, at full resolution
    assert out[10:20, 10:20].min() == 255


def test_view_is_validated_and_round_trips():
    cfg = PolicyConfig(view=[0.2, 0.2, 0.75])  # JSON gives lists
    assert cfg.view == (0.2, 0.2, 0.75)
    assert PolicyConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(PolicyError, match="view"):
        PolicyConfig(view=(0.5, 0.5, 0.6))  # sticks out of the image
    with pytest.raises(PolicyError, match="view"):
        PolicyConfig(view=(0.0, 0.0))
