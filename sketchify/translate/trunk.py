"""The ``fast`` path's residual trunk as one step: Winograd convs with their norms fused (native).

A ResNet generator's trunk is n blocks of ``x + norm(conv(pad(relu(norm(conv(pad(x)))))))`` on
one (C, H/4, W/4) map. Step by step in torch every op is a pass over that map; here, per image
and on one core, the blocks run on two reflection-padded buffers and the native kernels
(``native.py``): conv 1's outputs go straight into the interior of a padded buffer with their
norm's statistics gathered on the way out; the norm's affine and the ReLU apply as conv 2 reads
its tiles (reflection padding commutes with both); conv 2's normalized outputs are added into the
block's input buffer, which is re-padded in place for the next block. The GEMMs are the native
kernels' where they have them (AVX-512: ``Kernels.panel``), else torch's bmm.

Same arithmetic as the step-by-step ``fast`` path (Winograd F(8x8, 3x3), fp32, per-sample norms
with the biased variance), summed in another order: after nine blocks of 256 channels the two
agree to ~5e-4 of a map's largest value, each as far from the exact ``fp32`` path as the other
(measured; the tests bound both).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from sketchify.translate.generators import ResnetBlock
from sketchify.translate.native import Kernels
from sketchify.translate.winograd import DEFAULT_TILE, transformed_filters


@dataclass(frozen=True)
class _Norm:
    """A per-sample norm's constants: affine weight and bias (None: not affine) and eps."""

    weight: np.ndarray | None
    bias: np.ndarray | None
    eps: float

    def affine(self, stats: np.ndarray, count: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(scale, shift) with norm(y) = y * scale + shift, from the kernels' shifted sums."""
        pivot, s1, s2 = stats
        mean1 = s1 / count
        var = np.maximum(s2 / count - mean1 * mean1, 0.0)  # biased, as batch-of-one BN
        scale = 1.0 / np.sqrt(var + self.eps)
        if self.weight is not None:
            scale = scale * self.weight
        shift = -(pivot + mean1) * scale
        if self.bias is not None:
            shift = shift + self.bias
        return torch.from_numpy(scale.astype(np.float32)), torch.from_numpy(shift.astype(np.float32))


def _as64(t: torch.Tensor | None) -> np.ndarray | None:
    return None if t is None else t.detach().double().cpu().numpy()


def _norm(m: nn.Module) -> _Norm:
    return _Norm(_as64(getattr(m, "weight", None)), _as64(getattr(m, "bias", None)), float(m.eps))


def fusable(block: nn.Module, width: int = 8) -> bool:
    """A reflection-padded residual block with per-sample norms and a multiple of ``width``
    channels (the kernels' vector; every pix2pix ResNet's but ``norm none``): pad, conv 3x3,
    norm, ReLU, pad, conv 3x3, norm."""
    if not isinstance(block, ResnetBlock):
        return False
    mods = [m for m in block.conv_block if not isinstance(m, nn.Dropout)]  # off at inference
    norms = (nn.BatchNorm2d, nn.InstanceNorm2d)
    want = (nn.ReflectionPad2d, nn.Conv2d, norms, nn.ReLU, nn.ReflectionPad2d, nn.Conv2d, norms)
    if len(mods) != len(want) or not all(isinstance(m, k) for m, k in zip(mods, want, strict=True)):
        return False
    pads, convs = (mods[0], mods[4]), (mods[1], mods[5])
    return all(tuple(p.padding) == (1, 1, 1, 1) for p in pads) and all(
        c.kernel_size == (3, 3) and c.stride == (1, 1) and c.padding == (0, 0) and c.groups == 1
        and c.dilation == (1, 1) and c.in_channels == c.out_channels and c.in_channels % width == 0
        for c in convs
    )  # fmt: skip


@dataclass(frozen=True)
class _Conv:
    """A conv's Winograd filters (``transformed_filters``, in panels where ``panel``) and bias."""

    u: torch.Tensor
    bias: torch.Tensor | None

    @classmethod
    def of(cls, conv: nn.Conv2d, panel: int | None) -> _Conv:
        u = transformed_filters(conv.weight.detach().float(), DEFAULT_TILE, panel)
        bias = None if conv.bias is None else conv.bias.detach().float().contiguous()
        return cls(u, bias)


class _Block:
    def __init__(self, block: ResnetBlock, panel: int | None) -> None:
        mods = [m for m in block.conv_block if not isinstance(m, nn.Dropout)]
        conv1, norm1, conv2, norm2 = mods[1], mods[2], mods[5], mods[6]
        self.conv1, self.conv2 = _Conv.of(conv1, panel), _Conv.of(conv2, panel)
        self.norm1, self.norm2 = _norm(norm1), _norm(norm2)


def _ptr(t: torch.Tensor | np.ndarray) -> int:
    return t.data_ptr() if isinstance(t, torch.Tensor) else t.ctypes.data


class FusedResnetTrunk:
    """Consecutive ``fusable`` ResNet blocks as one inference step, (B, C, H, W) fp32 ->
    (B, C, H, W) channels-last, image by image."""

    def __init__(self, blocks: list[nn.Module], kernels: Kernels) -> None:
        if not blocks or not all(fusable(b, kernels.width) for b in blocks):
            raise ValueError("FusedResnetTrunk needs fusable ResnetBlocks")
        if kernels.m != DEFAULT_TILE:
            raise ValueError(f"kernels for F({kernels.m}) where the trunk uses F({DEFAULT_TILE})")
        self.k = kernels
        c = next(m for m in blocks[0].conv_block if isinstance(m, nn.Conv2d)).in_channels
        # our GEMMs where the kernels have them and the channels fill their panels, else bmm
        self.panel = kernels.panel if kernels.panel and c % kernels.panel == 0 else None
        self.blocks = [_Block(b, self.panel) for b in blocks]
        self._local = threading.local()  # per worker thread: its buffers

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        out = [self._one(x[i]) for i in range(x.shape[0])]
        return out[0] if len(out) == 1 else torch.cat(out)

    def _one(self, x: torch.Tensor) -> torch.Tensor:  # (C, H, W) -> (1, C, H, W) channels-last
        k, m = self.k, self.k.m
        c, h, w = x.shape
        th, tw = -(-h // m), -(-w // m)
        t = th * tw
        hp, wp = h + 2, w + 2
        row, px = wp * c, c  # strides of a padded buffer, in floats
        x = x.float()
        p, q, z, v, prod = self._buffers(h, w, c, t)
        stats = np.zeros((3, c))
        p[1:-1, 1:-1].copy_(x.permute(1, 2, 0))
        k.reflect1(_ptr(p), hp, wp, row, px, c)
        interior_p, interior_q = _ptr(p) + 4 * (row + px), _ptr(q) + 4 * (row + px)
        for blk in self.blocks:
            k.wino_in(_ptr(p), hp, wp, row, px, c, th, tw, None, None, 0, _ptr(v))
            self._gemms(v, blk.conv1.u, prod, t, c)
            stats[:] = 0.0
            k.wino_out(_ptr(prod), th, tw, c, _bias(blk.conv1), interior_q, h, w, row, px,
                       _ptr(stats))  # fmt: skip
            k.reflect1(_ptr(q), hp, wp, row, px, c)
            scale, shift = blk.norm1.affine(stats, h * w)
            k.wino_in(_ptr(q), hp, wp, row, px, c, th, tw, _ptr(scale), _ptr(shift), 1, _ptr(v))
            self._gemms(v, blk.conv2.u, prod, t, c)
            stats[:] = 0.0
            k.wino_out(_ptr(prod), th, tw, c, _bias(blk.conv2), _ptr(z), h, w, w * c, c,
                       _ptr(stats))  # fmt: skip
            scale, shift = blk.norm2.affine(stats, h * w)
            k.residual(interior_p, row, px, _ptr(z), w * c, c, h, w, c, _ptr(scale), _ptr(shift))
            k.reflect1(_ptr(p), hp, wp, row, px, c)
        y = x.new_empty(1, h, w, c)
        y[0].copy_(p[1:-1, 1:-1])
        return y.permute(0, 3, 1, 2)  # (1, C, H, W) with channels-last strides

    def _buffers(self, h: int, w: int, c: int, t: int) -> tuple[torch.Tensor, ...]:
        """This thread's work buffers for an (h, w, c) map, kept for the next image of that size:
        fresh ones are ~26 MB of new pages per image at 256 channels, each faulted in and zeroed
        by the kernel (reusing them: ~1% less time per image, measured)."""
        key = (h, w, c, t)
        cached = getattr(self._local, "buffers", None)
        if cached is None or cached[0] != key:
            n, f32 = self.k.n, torch.float32
            made = (
                torch.empty(h + 2, w + 2, c, dtype=f32),  # p: the block's input, padded
                torch.empty(h + 2, w + 2, c, dtype=f32),  # q: conv 1's raw output, padded
                torch.empty(h, w, c, dtype=f32),  # z: conv 2's raw output
                # tile-major (T, n*n, C): the kernels read and write a tile's points as a block
                torch.empty(t, n * n, c, dtype=f32),  # v: the transformed tiles
                torch.empty(t, n * n, c, dtype=f32),  # prod: the GEMMs' products
            )
            self._local.buffers = cached = (key, made)
        return cached[1]

    def _gemms(self, v: torch.Tensor, u: torch.Tensor, prod: torch.Tensor, t: int, c: int) -> None:
        """prod[:, a] = v[:, a] @ u[a] for every point a: each point's (T, C) matrix is read
        from the tile-major buffer with a row stride (bmm: as fast as a contiguous one)."""
        points = v.shape[1]
        if self.panel is None:
            torch.bmm(v.permute(1, 0, 2), u, out=prod.permute(1, 0, 2))
        else:
            self.k.gemm_points(_ptr(v), c, points * c, _ptr(u), c * c, _ptr(prod), c,
                               points * c, points, t, c, c)  # fmt: skip


def _bias(conv: _Conv) -> int | None:
    return None if conv.bias is None else _ptr(conv.bias)


class NativeNorm:
    """A per-sample norm (and the ReLU after it) on the native kernels, in place: one pass for
    the statistics, one for the affine (torch's channels-last group_norm took 1.7-1.8x as long).
    In place is safe where ``_compile`` puts it: right after a conv, whose output nothing else
    holds. Maps that are not channels-last fp32 go to ``fallback``."""

    def __init__(self, m: nn.Module, relu: bool, kernels: Kernels, fallback) -> None:
        self.norm, self.relu, self.k, self.fallback = _norm(m), relu, kernels, fallback

    def __call__(self, x: torch.Tensor) -> torch.Tensor:  # (B, C, H, W)
        b, c, h, w = x.shape
        if (x.dtype != torch.float32 or x.device.type != "cpu" or c % self.k.width
                or not x.is_contiguous(memory_format=torch.channels_last)):  # fmt: skip
            return self.fallback(x)
        stats = np.empty((3, c))
        for i in range(b):
            at = _ptr(x) + 4 * i * x.stride(0)
            self.k.norm_stats(at, h, w, w * c, c, c, _ptr(stats))
            scale, shift = self.norm.affine(stats, h * w)
            self.k.norm_apply(at, h, w, w * c, c, c, _ptr(scale), _ptr(shift), int(self.relu))
        return x
