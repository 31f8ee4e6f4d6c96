"""Winograd F(m x m, 3x3) and tap convs (the ``fast`` precision) against direct convolution."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from cpu_fixtures import CPUS, fake_cpu
from small_translator import checkpoint, photos
from torch.nn import functional as F

from sketchify.translate.backends import native
from sketchify.translate.backends.winograd import TapConv, WinogradConv3x3, matrices
from sketchify.translate.translator import Translator

# fp32 Winograd error relative to the output's largest magnitude (measured: ~3e-6 for F(4x4)
# on 256 channels); a wrong transform or a misplaced tile is off by O(1)
REL_TOL = {2: 2e-6, 4: 2e-5, 6: 1e-4, 8: 1e-3}  # F(8x8) measured: 2.4e-4 on 256 channels


@pytest.mark.parametrize("m", [2, 4, 6, 8])
def test_transform_matrices_compute_1d_correlation_exactly(m):
    at, g, bt = matrices(m)
    rng = np.random.default_rng(m)
    d, w = rng.normal(size=m + 2), rng.normal(size=3)
    want = np.correlate(d, w, mode="valid")  # y_i = sum_k w_k d_(i+k)
    np.testing.assert_allclose(at @ ((g @ w) * (bt @ d)), want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("m", [2, 4, 6, 8])
@pytest.mark.parametrize(
    ("cin", "cout", "h", "w"),
    [(8, 8, 66, 66), (5, 7, 9, 13), (3, 2, 3, 3), (16, 4, 18, 11), (4, 6, 7, 30)],
)
def test_winograd_equals_direct_conv(m, cin, cout, h, w):
    gen = torch.Generator().manual_seed(cin * 100 + h)
    x = torch.randn(2, cin, h, w, generator=gen)
    weight = torch.randn(cout, cin, 3, 3, generator=gen) / (3 * cin**0.5)
    bias = torch.randn(cout, generator=gen)
    for b in (bias, None):
        ref = F.conv2d(x.double(), weight.double(), None if b is None else b.double())
        got = WinogradConv3x3(weight, b, m)(x)
        assert got.shape == ref.shape and got.dtype == torch.float32 and got.is_contiguous()
        err = (got.double() - ref).abs().max().item()
        assert err <= REL_TOL[m] * ref.abs().max().item(), err
    # each image on its own: a batch changes no bit
    one = WinogradConv3x3(weight, bias, m)
    assert torch.equal(one(x)[1:], one(x[1:]))


def test_winograd_keeps_the_input_layout():
    """channels-last in (the fast path) gives channels-last out, with the same values as NCHW."""
    gen = torch.Generator().manual_seed(3)
    x = torch.randn(2, 16, 20, 19, generator=gen)
    conv = WinogradConv3x3(torch.randn(8, 16, 3, 3, generator=gen) / 12, None)
    nhwc = conv(x.contiguous(memory_format=torch.channels_last))
    assert nhwc.is_contiguous(memory_format=torch.channels_last)
    assert torch.equal(nhwc, conv(x))  # the same arithmetic either way


def test_winograd_rejects_other_kernels():
    with pytest.raises(ValueError, match="3x3 kernel"):
        WinogradConv3x3(torch.zeros(2, 2, 5, 5), None)


@pytest.mark.parametrize(("cout", "k"), [(1, 7), (3, 3)])
def test_tap_conv_equals_direct_conv(cout, k):
    gen = torch.Generator().manual_seed(k)
    x = torch.randn(2, 6, 20, 17, generator=gen)
    weight = torch.randn(cout, 6, k, k, generator=gen)
    bias = torch.randn(cout, generator=gen)
    ref = F.conv2d(x.double(), weight.double(), bias.double())
    got = TapConv(weight, bias)(x)
    assert got.shape == ref.shape
    assert (got.double() - ref).abs().max().item() <= 1e-5 * ref.abs().max().item()


def test_fast_precision_is_within_float_noise_of_fp32():
    ckpt, imgs = checkpoint(), photos()
    fast = Translator(ckpt, precision="fast", num_threads=1, batch_size=3)
    assert fast.precision == "fast" and fast.config["inference"]["precision"] == "fast"
    kinds = {type(step).__name__ for step in fast._steps}
    assert "TapConv" in kinds  # the last 7x7 conv; the Winograd convs sit in the residual blocks
    exact = Translator(ckpt, precision="fp32", num_threads=1).translate(imgs)
    got = fast.translate(imgs)
    diffs = [np.abs(a.astype(int) - b) for a, b in zip(exact, got, strict=True)]
    # stated tolerance: 0.05 gray levels on average, at most 2 anywhere (F(8x8)'s ~1e-4 relative
    # error can carry a truncation across two levels at a rare pixel; F(4x4) stays within 1)
    assert max(d.max() for d in diffs) <= 2
    assert np.mean([d.mean() for d in diffs]) <= 0.05
    assert all(e.std() > 1 for e in exact)  # real sketches, not constants
    alone = [fast.translate([im])[0] for im in imgs]
    assert all(np.array_equal(a, b) for a, b in zip(got, alone, strict=True))


def test_fast_path_runs_winograd_in_the_residual_blocks(monkeypatch):
    """The torch path (no compiler, or SKETCHIFY_NATIVE=0; test_native.py covers the other)."""
    monkeypatch.setenv(native.ENV_SWITCH, "0")
    native.kernels.cache_clear()
    calls = []
    real = WinogradConv3x3._one

    def counting(self, x):
        calls.append(tuple(x.shape))
        # (C, H, W) of a channels-last map: channels innermost, no layout copies between steps
        assert x.stride(0) == 1 and x.stride(2) == x.shape[0]
        return real(self, x)

    monkeypatch.setattr(WinogradConv3x3, "_one", counting)
    try:
        Translator(checkpoint(), precision="fast", num_threads=1).translate(photos()[:1])
    finally:
        native.kernels.cache_clear()
    assert len(calls) == 18  # 9 blocks x 2 convs, at 36/4 = 9 plus the reflection padding
    assert set(calls) == {(16, 11, 11)}


def test_auto_is_fast_on_cpus_without_native_bf16(monkeypatch, tmp_path):
    fake_cpu(monkeypatch, tmp_path, CPUS["xeon-avx512"])
    assert Translator(checkpoint(), precision="auto", num_threads=1).precision == "fast"


@pytest.mark.parametrize("precision", ["fast", "fp32"])
def test_images_on_parallel_workers_get_what_they_get_alone(precision):
    ckpt, imgs = checkpoint(), photos()
    try:
        two = Translator(ckpt, precision=precision, num_threads=2, batch_size=4)
        together = two.translate(imgs)
        assert torch.get_num_threads() == 2  # restored after the workers' one-thread runs
        one = Translator(ckpt, precision=precision, num_threads=1, batch_size=1)
        alone = [one.translate([im])[0] for im in imgs]
    finally:
        torch.set_num_threads(1)  # the suite's setting (tests/conftest.py)
    assert all(np.array_equal(a, b) for a, b in zip(together, alone, strict=True))
