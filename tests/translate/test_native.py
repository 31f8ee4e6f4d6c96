"""The native trunk kernels (``native.py``, ``trunk.py``) against torch's own arithmetic."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch
from native_required import kernels8, require_native  # noqa: F401  (a fixture)
from small_translator import checkpoint, photos
from torch.nn import functional as F

from sketchify.translate.backends import native
from sketchify.translate.backends.trunk import FusedResnetTrunk, fusable
from sketchify.translate.backends.winograd import WinogradConv3x3, transformed_filters
from sketchify.translate.generators import ResnetBlock
from sketchify.translate.translator import Translator, _compile, _run

K = native.kernels(8)
# every test that runs the kernels fails (never skips) where they should build and do not
needs_compiler = pytest.mark.usefixtures("kernels8")
# both vector widths on any machine (16 lanes compile to two 8-lane ops without AVX-512)
WIDTHS = {w: native._load(8, width=w) for w in (8, 16)} if K is not None else {}


def _conv(x: torch.Tensor, conv: WinogradConv3x3, scale=None, shift=None, k=None) -> tuple:
    """One native conv of a (H, W, C) map: (output (H-2, W-2, C), the kernels' stats)."""
    k = k or K
    h, w, c = x.shape
    oh, ow, m = h - 2, w - 2, k.m
    th, tw = -(-oh // m), -(-ow // m)
    v = torch.empty(th * tw, k.n * k.n, c)
    prod = torch.empty(th * tw, k.n * k.n, conv.cout)
    k.wino_in(x=x, h=h, w=w, sxh=w * c, sxw=c, c=c, th=th, tw=tw, v=v, scale=scale, shift=shift,
              relu=scale is not None)  # fmt: skip
    torch.bmm(v.permute(1, 0, 2), conv.u, out=prod.permute(1, 0, 2))
    y = torch.full((oh, ow, conv.cout), float("nan"))
    stats = np.zeros((3, conv.cout))
    k.wino_out(p=prod, th=th, tw=tw, c=conv.cout, bias=conv.bias, y=y, oh=oh, ow=ow,
               syh=ow * conv.cout, syw=conv.cout, stats=stats)  # fmt: skip
    return y, stats


@needs_compiler
@pytest.mark.parametrize("width", [8, 16])
@pytest.mark.parametrize(("c", "h", "w"), [(16, 66, 66), (16, 13, 21), (48, 3, 3), (32, 18, 10)])
def test_native_conv_equals_direct_conv(c, h, w, width):
    """Tiles inside, tiles past the edge (zeros in, outputs cropped), one-tile maps."""
    gen = torch.Generator().manual_seed(c + h)
    x = torch.randn(h, w, c, generator=gen)
    weight = torch.randn(c, c, 3, 3, generator=gen) / (3 * c**0.5)
    bias = torch.randn(c, generator=gen)
    for b in (bias, None):
        conv = WinogradConv3x3(weight, b)
        y, _ = _conv(x, conv, k=WIDTHS[width])
        ref = F.conv2d(x.permute(2, 0, 1)[None].double(), weight.double(),
                       None if b is None else b.double())[0].permute(1, 2, 0)  # fmt: skip
        assert not y.isnan().any()  # every output written, none past the map
        err = (y.double() - ref).abs().max()
        assert err <= 1e-3 * ref.abs().max()  # F(8x8)'s own error; a misplaced tile is O(1)
        torch_path = conv(x.permute(2, 0, 1)[None])[0].permute(1, 2, 0)
        assert err <= 2 * (torch_path.double() - ref).abs().max()  # as exact as the torch path


@needs_compiler
@pytest.mark.parametrize("width", [8, 16])
def test_native_conv_applies_the_norm_and_relu_as_it_reads(width):
    gen = torch.Generator().manual_seed(5)
    c, h, w = 16, 20, 27
    x = torch.randn(h, w, c, generator=gen) * 3 + 1
    scale, shift = torch.rand(c, generator=gen) + 0.5, torch.randn(c, generator=gen)
    weight = torch.randn(c, c, 3, 3, generator=gen) / 12
    conv = WinogradConv3x3(weight, None)
    y, _ = _conv(x, conv, scale, shift, k=WIDTHS[width])
    ref = F.conv2d((x * scale + shift).relu().permute(2, 0, 1)[None].double(), weight.double())
    ref = ref[0].permute(1, 2, 0)
    assert (y.double() - ref).abs().max() <= 1e-3 * ref.abs().max()


@needs_compiler
def test_native_stats_give_the_mean_and_biased_variance_even_for_large_means():
    gen = torch.Generator().manual_seed(6)
    c, h, w = 16, 19, 22
    x = torch.randn(h, w, c, generator=gen)
    weight = torch.randn(c, c, 3, 3, generator=gen) / 10
    bias = torch.zeros(c)
    bias[3] = 1e4  # mean 1e4 over a spread of ~1: sums of squares around 0 would lose it
    y, stats = _conv(x, WinogradConv3x3(weight, bias))
    pivot, s1, s2 = stats
    n = y.shape[0] * y.shape[1]
    mean, var = pivot + s1 / n, s2 / n - (s1 / n) ** 2
    ref = y.double().reshape(-1, c)
    np.testing.assert_allclose(mean, ref.mean(0).numpy(), rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(var, ref.var(0, correction=0).numpy(), rtol=1e-4)


@needs_compiler
def test_residual_and_reflection_padding():
    gen = torch.Generator().manual_seed(7)
    c, h, w = 16, 9, 12
    x = torch.randn(h, w, c, generator=gen)
    z = torch.randn(h, w, c, generator=gen)
    scale, shift = torch.randn(c, generator=gen), torch.randn(c, generator=gen)
    p = torch.zeros(h + 2, w + 2, c)
    p[1:-1, 1:-1] = x
    row = (w + 2) * c
    K.residual(x=p, x_at=row + c, sxh=row, sxw=c, z=z, szh=w * c, szw=c, h=h, w=w, c=c,
               scale=scale, shift=shift)  # fmt: skip
    K.reflect1(p=p, hp=h + 2, wp=w + 2, sph=row, spw=c, c=c)
    want = F.pad((x + z * scale + shift).permute(2, 0, 1)[None], (1, 1, 1, 1), mode="reflect")
    torch.testing.assert_close(p, want[0].permute(1, 2, 0), rtol=1e-6, atol=1e-6)


def _packed(b: torch.Tensor, panel: int) -> torch.Tensor:
    """(P, K, N) -> (P, N/panel, K, panel): the layout ``gemm_points`` streams."""
    p, k, n = b.shape
    return b.reshape(p, k, n // panel, panel).permute(0, 2, 1, 3).contiguous()


@needs_compiler
@pytest.mark.parametrize("width", [8, 16])
@pytest.mark.parametrize(("rows", "depth"), [(64, 40), (13, 8), (1, 24), (8, 16)])
def test_native_gemms_equal_matmul(width, rows, depth):
    """Each point's (rows, depth) matrix read from a tile-major buffer with a row stride, as the
    trunk keeps them; rows past the last full register tile; filters in panels of 2 vectors."""
    k, points, panel = WIDTHS[width], 3, 2 * width
    cols = 2 * panel
    gen = torch.Generator().manual_seed(rows + depth)
    a = torch.randn(rows, points, depth, generator=gen)  # tile-major: (tiles, points, channels)
    b = torch.randn(points, depth, cols, generator=gen)
    c = torch.full((rows, points, cols), float("nan"))
    packed = _packed(b, panel)  # held: a pointer to a temporary would dangle
    gemm = {"a": a, "sa": depth, "lda": points * depth, "b": packed, "sb": depth * cols,
            "sc": cols, "ldc": points * cols, "points": points, "cols": cols, "depth": depth}
    k.gemm_points(**gemm, c=c, rows=rows)
    want = torch.bmm(a.permute(1, 0, 2).double(), b.double()).permute(1, 0, 2)
    torch.testing.assert_close(c.double(), want, rtol=1e-5, atol=1e-5 * depth**0.5)
    # a row's sums do not depend on how many rows there are (an image's bits, whatever its batch)
    first = torch.full((1, points, cols), float("nan"))
    k.gemm_points(**gemm, c=first, rows=1)
    assert torch.equal(first[0], c[0])


def test_filters_in_panels_are_the_plain_filters_rearranged():
    weight = torch.randn(64, 24, 3, 3, generator=torch.Generator().manual_seed(3))
    plain = transformed_filters(weight, 8)
    panels = transformed_filters(weight, 8, panel=32)
    assert panels.shape == (100, 2, 24, 32)
    torch.testing.assert_close(panels, _packed(plain, 32), rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match="panels of 48"):
        transformed_filters(weight, 8, panel=48)


def _blocks(norm: str, dim: int = 16, n: int = 3, seed: int = 0) -> list[ResnetBlock]:
    torch.manual_seed(seed)
    blocks = [ResnetBlock(dim, norm, use_dropout=False) for _ in range(n)]
    for b in blocks:
        for m in b.modules():
            if isinstance(m, torch.nn.Conv2d):
                m.reset_parameters()
            if isinstance(m, torch.nn.BatchNorm2d):
                m.weight.data.uniform_(0.5, 1.5)
                m.bias.data.uniform_(-0.3, 0.3)
    return blocks


@needs_compiler
@pytest.mark.parametrize(("width", "dim"), [(8, 16), (8, 24), (16, 16), (16, 32)])
@pytest.mark.parametrize("norm", ["batch", "instance"])
@pytest.mark.parametrize(("h", "w"), [(16, 16), (11, 19)])
def test_fused_trunk_equals_the_step_by_step_fast_path(norm, h, w, width, dim):
    """BatchNorm (PhotoSketch's per-image statistics, affine) and InstanceNorm (no affine, conv
    biases); maps that do and do not split into 8x8 tiles; the GEMMs ours (channels in panels of
    two vectors) or, where the channels do not fill them, torch's."""
    blocks = _blocks(norm, dim=dim)
    assert all(fusable(b) for b in blocks)
    trunk = FusedResnetTrunk(blocks, WIDTHS[width])
    assert trunk.panel == (2 * width if dim % (2 * width) == 0 else None)
    cpu = torch.device("cpu")
    steps = _compile(blocks, torch.float32, cpu, winograd=True)
    exact = _compile(blocks, torch.float32, cpu, winograd=False)
    x = torch.randn(2, dim, h, w).relu().contiguous(memory_format=torch.channels_last)
    with torch.inference_mode():
        got = trunk(x)
        want = _run(steps, x.clone())
        ref = _run(exact, x.contiguous().clone())
    assert got.shape == x.shape and got.is_contiguous(memory_format=torch.channels_last)
    scale = ref.abs().max().item()
    assert (got - want).abs().max().item() <= 2e-4 * scale
    assert (got - ref).abs().max().item() <= 2e-3 * scale  # as close to exact as the steps are
    with torch.inference_mode():
        assert torch.equal(trunk(x[1:]), got[1:])  # an image's bits do not depend on its batch
        trunk(torch.randn(1, dim, 9, 9).contiguous(memory_format=torch.channels_last))
        assert torch.equal(trunk(x), got)  # nor on what the thread's buffers held before


def test_blocks_the_trunk_cannot_take_are_left_to_the_steps():
    assert not fusable(_blocks("none", n=1)[0])  # no norms: conv biases and no statistics
    assert not fusable(_blocks("batch", dim=12, n=1)[0])  # not a multiple of 8 channels
    assert fusable(_blocks("batch", dim=8, n=1)[0])
    assert not fusable(_blocks("batch", dim=8, n=1)[0], width=16)  # AVX-512's vectors: 16


@needs_compiler
def test_translator_fast_runs_the_native_trunk_and_says_so(monkeypatch):
    ckpt, imgs = checkpoint(), photos()
    fast = Translator(ckpt, precision="fast", num_threads=1)
    assert fast.kernels == "native"
    assert sum(isinstance(s, FusedResnetTrunk) for s in fast._steps) == 1
    monkeypatch.setenv(native.ENV_SWITCH, "0")
    native.kernels.cache_clear()
    try:
        plain = Translator(ckpt, precision="fast", num_threads=1)
    finally:
        native.kernels.cache_clear()
    assert plain.kernels == "torch"
    assert not any(isinstance(s, FusedResnetTrunk) for s in plain._steps)
    exact = Translator(ckpt, precision="fp32", num_threads=1)
    want = exact.translate(imgs)
    for got in (fast.translate(imgs), plain.translate(imgs)):  # the fast precision's tolerance
        diffs = [np.abs(x.astype(int) - y) for x, y in zip(got, want, strict=True)]
        assert max(d.max() for d in diffs) <= 2 and np.mean([d.mean() for d in diffs]) <= 0.05


def _fallback_lines(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if "native kernels" in r.getMessage()]


def test_no_compiler_means_the_torch_path_in_one_log_line(monkeypatch, tmp_path, caplog):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setattr(native, "compiler", lambda: None)
    native.kernels.cache_clear()
    try:
        with caplog.at_level(logging.WARNING, logger="sketchify"):
            assert native.kernels(8) is None
            assert native.kernels(8) is None  # asked again: no second line
        (line,) = _fallback_lines(caplog)
        assert "no C compiler" in line and "torch fast path runs instead" in line
        assert "no C compiler" in native.unavailable(8)
        monkeypatch.delenv("CI", raising=False)
        with pytest.raises(pytest.skip.Exception):  # no compiler at all, not CI: a skip
            require_native(8)
        monkeypatch.setenv("CI", "true")
        with pytest.raises(pytest.fail.Exception, match="no C compiler"):  # under CI: a failure
            require_native(8)
    finally:
        native.kernels.cache_clear()


def test_a_failed_build_is_one_log_line_and_fails_the_native_tests(monkeypatch, tmp_path, caplog):
    """A syntax error in the shipped C: the kernels are None, one line names the compiler's
    error and the torch path, and the native tests fail (with a compiler, never a skip)."""
    if native.compiler() is None:
        require_native(8)  # skips (or fails under CI): this needs a compiler to break a build
    csrc = tmp_path / "csrc"
    csrc.mkdir()
    for name in native.SHIPPED:
        (csrc / name).write_text((native.CSRC / name).read_text())
    with open(csrc / "kernels.c", "a") as fh:
        fh.write("\nvoid broken(void) { int x = ; }\n")
    monkeypatch.setattr(native, "CSRC", csrc)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    native.kernels.cache_clear()
    try:
        with caplog.at_level(logging.WARNING, logger="sketchify"):
            assert native.kernels(8) is None
        (line,) = _fallback_lines(caplog)
        assert "failed (exit" in line and "kernels.c:" in line and "error" in line
        assert str(tmp_path) not in line  # the build's temporary folder is cut off
        assert line.endswith("the torch fast path runs instead")
        assert list((tmp_path / "sketchify" / "native").glob("*.so")) == []  # nothing half-built
        monkeypatch.delenv("CI", raising=False)
        with pytest.raises(pytest.fail.Exception, match=r"did not build.*kernels\.c"):
            require_native(8)
    finally:
        native.kernels.cache_clear()


def test_a_warning_fails_the_build(monkeypatch, tmp_path):
    """-Wall -Werror: an unused variable is a failed build, not a library."""
    if native.compiler() is None:
        require_native(8)
    csrc = tmp_path / "csrc"
    csrc.mkdir()
    for name in native.SHIPPED:
        (csrc / name).write_text((native.CSRC / name).read_text())
    with open(csrc / "kernels.c", "a") as fh:
        fh.write("\nint unused_variable(void) { int x; return 0; }\n")
    monkeypatch.setattr(native, "CSRC", csrc)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    with pytest.raises(native.BuildError, match="unused"):
        native._load(8)


def test_a_compiler_that_fails_is_named(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    broken = tmp_path / "cc"  # fails to compile, with one line of its own
    broken.write_text('#!/bin/sh\necho "cc: fatal error: out of licences" >&2\nexit 4\n')
    broken.chmod(0o755)
    monkeypatch.setattr(native, "compiler", lambda: str(broken))
    with pytest.raises(native.BuildError, match=r"failed \(exit 4\): cc: fatal error: out of"):
        native._load(8)


@needs_compiler
def test_kernels_are_built_once_into_the_cache(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    built = native._load(8)
    assert built is not None and built.path.parent == tmp_path / "sketchify" / "native"
    stamp = built.path.stat().st_mtime_ns
    again = native._load(8)  # the cached build, not a second compile
    assert again.path == built.path and again.path.stat().st_mtime_ns == stamp
    assert built.path.parent.stat().st_mode & 0o022 == 0  # no one else may plant a library


@needs_compiler
@pytest.mark.parametrize("width", [8, 16])
@pytest.mark.parametrize(("kind", "relu"), [("batch", True), ("instance", False)])
def test_native_norm_equals_group_norm(kind, relu, width):
    from sketchify.translate.backends.trunk import NativeNorm
    from sketchify.translate.translator import _SampleNorm

    gen = torch.Generator().manual_seed(8)
    c = 32
    m = torch.nn.BatchNorm2d(c) if kind == "batch" else torch.nn.InstanceNorm2d(c)
    if kind == "batch":
        m.weight.data.uniform_(0.5, 1.5, generator=gen)
        m.bias.data.uniform_(-0.3, 0.3, generator=gen)
    x = torch.randn(2, c, 13, 17, generator=gen) * 2 + 50  # a large mean: shifted sums hold
    x = x.contiguous(memory_format=torch.channels_last)
    ref = _SampleNorm(m, relu, torch.device("cpu"))
    norm = NativeNorm(m, relu, WIDTHS[width], fallback=ref)
    x64 = x.double()
    exact = (x64 - x64.mean((2, 3), keepdim=True)) / (
        x64.var((2, 3), correction=0, keepdim=True) + m.eps
    ).sqrt()
    if kind == "batch":
        exact = exact * m.weight.double().view(1, c, 1, 1) + m.bias.double().view(1, c, 1, 1)
    exact = exact.relu() if relu else exact
    got = norm(x.clone())
    assert got.is_contiguous(memory_format=torch.channels_last)
    # within fp32 rounding of exact (torch's group_norm, for this mean of 50: ~1e-3)
    assert (got.double() - exact).abs().max() <= 2e-5
    nchw = x.contiguous()  # not channels-last: the fallback, group_norm's values
    assert torch.equal(norm(nchw.clone()), ref(nchw.clone()))


@needs_compiler
@pytest.mark.parametrize(("cout", "k", "pad"), [(1, 7, 3), (3, 3, 1), (2, 5, 4)])
def test_tap_conv_folds_the_reflection_padding(cout, k, pad):
    from sketchify.translate.backends.winograd import TapConv

    gen = torch.Generator().manual_seed(k)
    x = torch.randn(2, 16, 11, 14, generator=gen).contiguous(memory_format=torch.channels_last)
    weight = torch.randn(cout, 16, k, k, generator=gen)
    bias = torch.randn(cout, generator=gen)
    padded = F.pad(x.double(), (pad,) * 4, mode="reflect")
    ref = F.conv2d(padded, weight.double(), bias.double())
    got = TapConv(weight, bias, pad, K)(x)
    assert got.shape == ref.shape
    assert (got.double() - ref).abs().max().item() <= 1e-5 * ref.abs().max().item()


@needs_compiler
def test_the_avx2_switch_builds_eight_lane_kernels_for_haswell(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setenv(native.ENV_SWITCH, "avx2")
    k = native._load(8)
    assert k is not None and k.width == 8
    assert k.panel == 16  # our GEMMs, in panels of two 8-lane vectors
    y, _ = _conv(torch.randn(10, 10, 16), WinogradConv3x3(torch.randn(16, 16, 3, 3) / 12, None), k=k)
    assert y.shape == (8, 8, 16) and not y.isnan().any()


@needs_compiler
def test_our_gemms_run_unless_switched_to_bmm(monkeypatch, tmp_path):
    assert native._load(8, width=16).panel == 32 and native._load(8, width=8).panel == 16
    monkeypatch.setenv(native.ENV_SWITCH, "bmm")
    k = native._load(8, width=16)
    assert k is not None and k.panel is None
    assert FusedResnetTrunk(_blocks("batch", dim=32, n=1), k).panel is None
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setenv(native.ENV_SWITCH, "avx2, bmm")  # the switches combine
    k = native._load(8)
    assert k is not None and (k.width, k.panel) == (8, None)


@needs_compiler
def test_a_damaged_cached_build_is_made_again(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    path = native._plan(8)[-1]  # where the build goes (never loaded in this process)
    path.parent.mkdir(parents=True)
    path.write_bytes(b"not a shared library")  # e.g. a disk that filled up mid-write
    built = native._load(8)
    assert built is not None and built.path == path and path.stat().st_size > 1000


@needs_compiler
def test_the_kernels_refuse_buffers_that_do_not_fit_instead_of_writing_past_them():
    """Every call is checked before it reaches C: a wrong stride, shape, dtype, layout or
    offset raises KernelArgumentError naming the kernel and the buffer, and nothing is written."""
    c, h, w = 16, 6, 7
    x = np.ones((h, w, c), np.float32)
    stats = np.zeros((3, c))
    ok = {"x": x, "h": h, "w": w, "sxh": w * c, "sxw": c, "c": c}
    K.norm_stats(**ok, stats=stats)  # the right strides: fine
    assert stats[0, 0] == 1.0
    bad = [
        ({**ok, "sxh": (w + 1) * c}, "norm_stats: x holds 672 elements; the call reaches"),
        ({**ok, "x_at": c}, "the call reaches element 688"),
        ({**ok, "x": x.astype(np.float64)}, "x is float64, not float32"),
        ({**ok, "x": np.ones((w, h, c), np.float32).transpose(1, 0, 2)}, "not C-contiguous"),
        ({**ok, "c": 12}, "12 channels are not vectors of"),
        ({**ok, "h": -1}, "h must be a non-negative integer"),
    ]
    for args, message in bad:
        with pytest.raises(native.KernelArgumentError, match=message):
            K.norm_stats(**args, stats=stats)
    with pytest.raises(native.KernelArgumentError, match="stats holds 30 elements"):
        K.norm_stats(**{**ok, "c": c}, stats=np.zeros((3, 10)))
    with pytest.raises(native.KernelArgumentError, match="stats is float32, not float64"):
        K.norm_stats(**ok, stats=stats.astype(np.float32))
    one = np.ones(c, np.float32)
    y = torch.zeros(2, c, h, w)  # a tensor: its element count bounds the call the same way
    K.norm_apply(x=y, x_at=y.stride(0), h=h, w=w, sxh=w * c, sxw=c, c=c, scale=one, shift=one,
                 relu=True)  # sample 1 of 2: fits exactly  # fmt: skip
    with pytest.raises(native.KernelArgumentError, match="x holds 1344 elements"):
        K.norm_apply(x=y, x_at=y.stride(0) + c, h=h, w=w, sxh=w * c, sxw=c, c=c, scale=one,
                     shift=one, relu=True)  # one pixel too far  # fmt: skip
    with pytest.raises(native.KernelArgumentError, match="scale is float64, not float32"):
        K.norm_apply(**ok, scale=stats[0], shift=stats[0], relu=True)
    with pytest.raises(native.KernelArgumentError, match="not dense"):
        K.norm_apply(x=torch.zeros(h, 2 * w, c)[:, ::2], h=h, w=w, sxh=w * c, sxw=c, c=c,
                     scale=one, shift=one, relu=False)  # fmt: skip
    with pytest.raises(native.KernelArgumentError, match="scale and shift go together"):
        K.norm_apply(**ok, scale=one, shift=None, relu=False)
    out = np.full((h - 2, w - 2, c), 7.0, np.float32)
    v = np.zeros((1, K.n * K.n, c), np.float32)
    with pytest.raises(native.KernelArgumentError, match="do not cover"):
        K.wino_out(p=v, th=1, tw=1, c=c, y=out, oh=K.m + 1, ow=1, syh=c, syw=c)
    with pytest.raises(native.KernelArgumentError, match="y holds 320 elements"):
        K.wino_out(p=v, th=1, tw=1, c=c, y=out, oh=h - 2, ow=w - 2, syh=w * c, syw=c)
    assert (out == 7.0).all()  # nothing written by a refused call
    with pytest.raises(native.KernelArgumentError, match="columns are not panels"):
        K.gemm_points(a=v, sa=0, lda=c, b=v, sb=0, c=v, sc=0, ldc=c, points=1, rows=1,
                      cols=K.width, depth=1)  # fmt: skip
    with pytest.raises(TypeError):  # keyword-only: positional pointers are gone
        K.reflect1(x.ctypes.data, h, w, w * c, c, c)
