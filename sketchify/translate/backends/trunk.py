"""The ``fast`` path's residual trunk as one torch step, for generators the engine does not run.

``engine.Trunk`` runs n blocks of ``x + norm(conv(pad(relu(norm(conv(pad(x)))))))`` on one
(C, H/4, W/4) map with Winograd F(8x8, 3x3) and the norms fused (see there); ``Translator`` runs
the whole generator on ``engine.ResnetEngine`` where it can. What is left to this module: the
trunk as one step among torch's (``compile_generator``) for ResNets the engine refuses (channel
counts off its vectors; the GEMMs then run on torch's bmm where the filters do not fill the
native panels), and ``NativeNorm``, the other per-sample norms in place on the same kernels.

Same arithmetic as the step-by-step ``fast`` path (Winograd F(8x8, 3x3), fp32, per-sample norms
with the biased variance), summed in another order: after nine blocks of 256 channels the two
agree to ~5e-4 of a map's largest value, each as far from the exact ``fp32`` path as the other
(measured; the tests bound both).
"""

from __future__ import annotations

import threading

import numpy as np
import torch
from torch import nn

from sketchify.translate.backends.engine import Norm, Trunk, TrunkBlock, TrunkConv, per_thread
from sketchify.translate.backends.native import Kernels
from sketchify.translate.backends.toomcook import DEFAULT_TILE
from sketchify.translate.backends.winograd import transformed_filters
from sketchify.translate.generators import ResnetBlock


def _as64(t: torch.Tensor | None) -> np.ndarray | None:
    return None if t is None else t.detach().double().cpu().numpy()


def _norm(m: nn.Module) -> Norm:
    return Norm(_as64(getattr(m, "weight", None)), _as64(getattr(m, "bias", None)), float(m.eps))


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


def _trunk_block(block: ResnetBlock, k: Kernels, panel: int | None) -> TrunkBlock:
    mods = [m for m in block.conv_block if not isinstance(m, nn.Dropout)]
    conv1, norm1, conv2, norm2 = mods[1], mods[2], mods[5], mods[6]
    return TrunkBlock(_trunk_conv(conv1, k, panel), _norm(norm1), _trunk_conv(conv2, k, panel),
                      _norm(norm2))  # fmt: skip


def _trunk_conv(conv: nn.Conv2d, k: Kernels, panel: int | None) -> TrunkConv:
    # torch's fp32 transform, as this step always had: its sketches keep their bits (the
    # engine's float64 one rounds differently, and its sketches say "engine")
    u = transformed_filters(conv.weight.detach().float().cpu(), k.m, panel).numpy()
    bias = None if conv.bias is None else conv.bias.detach().float().cpu().numpy().copy()
    return TrunkConv(u, bias)


def _bmm(v: np.ndarray, u: np.ndarray, prod: np.ndarray, t: int, c: int) -> None:
    """The Winograd GEMMs by torch's bmm, for channel counts that do not fill our panels: each
    point's (T, C) matrix read from the tile-major buffer with a row stride."""
    tv, tu, tp = torch.from_numpy(v), torch.from_numpy(u), torch.from_numpy(prod)
    torch.bmm(tv.permute(1, 0, 2), tu, out=tp.permute(1, 0, 2))


class FusedResnetTrunk:
    """Consecutive ``fusable`` ResNet blocks as one inference step, (B, C, H, W) fp32 ->
    (B, C, H, W) channels-last, image by image, on ``engine.Trunk`` (the torch-free engine's
    trunk: the same code, hence the same bits)."""

    def __init__(self, blocks: list[nn.Module], kernels: Kernels) -> None:
        if not blocks or not all(fusable(b, kernels.width) for b in blocks):
            raise ValueError("FusedResnetTrunk needs fusable ResnetBlocks")
        if kernels.m != DEFAULT_TILE:
            raise ValueError(f"kernels for F({kernels.m}) where the trunk uses F({DEFAULT_TILE})")
        self.k = kernels
        c = next(m for m in blocks[0].conv_block if isinstance(m, nn.Conv2d)).in_channels
        # our GEMMs where the kernels have them and the channels fill their panels, else bmm
        self.panel = kernels.panel if kernels.panel and c % kernels.panel == 0 else None
        made = [_trunk_block(b, kernels, self.panel) for b in blocks]
        self.trunk = Trunk(made, kernels, self.panel, gemms=_bmm)
        self._local = threading.local()  # per worker thread: its padded input buffer

    @property
    def blocks(self) -> list[TrunkBlock]:
        return self.trunk.blocks

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        out = [self._one(x[i]) for i in range(x.shape[0])]
        return out[0] if len(out) == 1 else torch.cat(out)

    def _one(self, x: torch.Tensor) -> torch.Tensor:  # (C, H, W) -> (1, C, H, W) channels-last
        c, h, w = x.shape
        p = self._padded(h, w, c)
        torch.from_numpy(p)[1:-1, 1:-1].copy_(x.float().permute(1, 2, 0))
        self.trunk.run(p)
        y = x.new_empty(1, h, w, c, dtype=torch.float32)
        y[0].copy_(torch.from_numpy(p)[1:-1, 1:-1])
        return y.permute(0, 3, 1, 2)  # (1, C, H, W) with channels-last strides

    def _padded(self, h: int, w: int, c: int) -> np.ndarray:
        return per_thread(self._local, (h, w, c), lambda: np.empty((h + 2, w + 2, c), np.float32))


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
        for i in range(b):  # sample i's (H, W, C) pixels, channels-last
            where = {"x": x, "x_at": i * x.stride(0), "h": h, "w": w, "sxh": w * c, "sxw": c,
                     "c": c}  # fmt: skip
            self.k.norm_stats(**where, stats=stats)
            scale, shift = self.norm.affine(stats, h * w)
            self.k.norm_apply(**where, scale=scale, shift=shift, relu=self.relu)
        return x
