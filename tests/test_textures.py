"""Procedural textures for domain randomisation: seeded, in range, and never an outline."""

import numpy as np
import pytest

from sketchify.textures import KINDS, photometric, retexture, texture


@pytest.mark.parametrize("kind", KINDS)
def test_each_kind_is_seeded_and_in_range(kind):
    a = texture(np.random.default_rng(5), 40, 56, kind)
    b = texture(np.random.default_rng(5), 40, 56, kind)
    assert a.shape == (40, 56, 3) and a.dtype == np.float32
    assert np.array_equal(a, b)
    assert a.min() >= 0.0 and a.max() <= 1.0
    other = texture(np.random.default_rng(6), 40, 56, kind)
    assert not np.array_equal(a, other)


def test_unknown_kind_is_refused():
    with pytest.raises(ValueError, match="unknown texture kind"):
        texture(np.random.default_rng(0), 8, 8, "plaid")


def test_retexture_paints_regions_and_keeps_their_shading():
    rgb = np.zeros((32, 32, 3), np.uint8)
    rgb[:, :16] = (200, 60, 60)
    rgb[:, 16:] = (40, 40, 200)
    rgb[16:, :16] = (100, 30, 30)  # a shadowed half of region 1
    labels = np.zeros((32, 32), np.int32)
    labels[:, 16:] = 2
    out = retexture(rgb, labels, [0, 2], np.random.default_rng(1), keep=0.0, blend=(1.0, 1.0))
    assert out.shape == rgb.shape and not np.array_equal(out, rgb)
    lit, shadow = out[:16, :16].mean(), out[16:, :16].mean()
    assert shadow < lit  # the shadow survives the new texture
    kept = retexture(rgb, labels, [0, 2], np.random.default_rng(1), keep=1.0)
    assert np.array_equal(kept, rgb)


def test_photometric_is_seeded():
    rgb = np.random.default_rng(0).integers(0, 256, (24, 24, 3), dtype=np.uint8)
    a, b = photometric(rgb, np.random.default_rng(3)), photometric(rgb, np.random.default_rng(3))
    assert np.array_equal(a, b) and a.dtype == np.uint8 and not np.array_equal(a, rgb)
