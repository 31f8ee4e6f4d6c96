"""EfficientNet B0-B3 (Tan & Le 2019) from scratch, as RT-1's image tokenizer.

Only the convolutional trunk: the stem, the MBConv stages and the 1x1 head conv; no pooling and no
classifier, since the policy tokenizes the feature map. ``in_channels`` is 6 for RT-Sketch's early
fusion (goal + frame) and 3 for RT-1. With ``film_dim`` every MBConv block is followed by FiLM on
a conditioning vector (RT-1's language conditioning), initialised to the identity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

# B0's stages: (expand ratio, kernel, stride, output channels, repeats). Every other variant is
# this table scaled by a width multiplier (channels) and a depth multiplier (repeats).
B0_STAGES: tuple[tuple[int, int, int, int, int], ...] = (
    (1, 3, 1, 16, 1),
    (6, 3, 2, 24, 2),
    (6, 5, 2, 40, 2),
    (6, 3, 2, 80, 3),
    (6, 5, 1, 112, 3),
    (6, 5, 2, 192, 4),
    (6, 3, 1, 320, 1),
)
STEM_CHANNELS = 32
HEAD_CHANNELS = 1280
SE_RATIO = 0.25  # squeeze-excite width, relative to the block's input channels


def round_channels(channels: float, width_mult: float, divisor: int = 8) -> int:
    """Channels scaled by ``width_mult``, to a multiple of ``divisor``, never 10% below."""
    scaled = channels * width_mult
    rounded = max(divisor, int(scaled + divisor / 2) // divisor * divisor)
    return rounded + divisor if rounded < 0.9 * scaled else rounded


def round_repeats(repeats: int, depth_mult: float) -> int:
    return math.ceil(repeats * depth_mult)


@dataclass(frozen=True)
class BlockSpec:
    in_channels: int
    out_channels: int
    expand: int
    kernel: int
    stride: int


OUTPUT_STRIDES = (8, 16, 32)


def block_specs(width_mult: float, depth_mult: float, output_stride: int = 32) -> list[BlockSpec]:
    """Every MBConv block of the scaled network, in order. With ``output_stride`` < 32 the
    stride-2 blocks past it keep the resolution (stride 1), so a small input still leaves a
    feature map with room for where things are: 64 px at 32 is 2 x 2, at 16 it is 4 x 4."""
    specs = []
    channels = round_channels(STEM_CHANNELS, width_mult)
    total = 2  # the stem's
    for expand, kernel, stride, out, repeats in B0_STAGES:
        out_channels = round_channels(out, width_mult)
        if stride == 2 and total >= output_stride:
            stride = 1
        total *= stride
        for i in range(round_repeats(repeats, depth_mult)):
            specs.append(BlockSpec(channels, out_channels, expand, kernel, stride if i == 0 else 1))
            channels = out_channels
    return specs


def conv_bn_act(cin: int, cout: int, kernel: int, stride: int = 1, groups: int = 1,
                act: type[nn.Module] | None = nn.SiLU) -> nn.Sequential:
    layers: list[nn.Module] = [
        nn.Conv2d(cin, cout, kernel, stride, kernel // 2, groups=groups, bias=False),
        nn.BatchNorm2d(cout),
    ]
    if act is not None:
        layers.append(act())
    return nn.Sequential(*layers)


class SqueezeExcite(nn.Module):
    def __init__(self, channels: int, reduced: int, act: type[nn.Module] = nn.SiLU) -> None:
        super().__init__()
        self.reduce = nn.Conv2d(channels, reduced, 1)
        self.act = act()
        self.expand = nn.Conv2d(reduced, channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (N, C, H, W)
        scale = x.mean((2, 3), keepdim=True)  # (N, C, 1, 1)
        scale = self.expand(self.act(self.reduce(scale))).sigmoid()
        return x * scale


class MBConv(nn.Module):
    """Inverted residual: 1x1 expand, depthwise kxk, squeeze-excite, 1x1 project (+ skip)."""

    def __init__(self, spec: BlockSpec, act: type[nn.Module] = nn.SiLU) -> None:
        super().__init__()
        mid = spec.in_channels * spec.expand
        self.expand = conv_bn_act(spec.in_channels, mid, 1, act=act) if spec.expand != 1 else nn.Identity()
        self.depthwise = conv_bn_act(mid, mid, spec.kernel, spec.stride, groups=mid, act=act)
        self.se = SqueezeExcite(mid, max(1, int(spec.in_channels * SE_RATIO)), act)
        self.project = conv_bn_act(mid, spec.out_channels, 1, act=None)
        self.residual = spec.stride == 1 and spec.in_channels == spec.out_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.project(self.se(self.depthwise(self.expand(x))))
        return x + y if self.residual else y


class FiLM(nn.Module):
    """x * (1 + gamma(c)) + beta(c) per channel; zero-initialised, so the identity at first."""

    def __init__(self, cond_dim: int, channels: int) -> None:
        super().__init__()
        self.proj = nn.Linear(cond_dim, 2 * channels)
        nn.init.zeros_(self.proj.weight)
        nn.init.zeros_(self.proj.bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:  # (N, C, H, W), (N, E)
        gamma, beta = self.proj(cond).to(x.dtype)[:, :, None, None].chunk(2, dim=1)
        return x * (1 + gamma) + beta


class EfficientNet(nn.Module):
    """``forward(x (N, in_channels, H, W), cond (N, film_dim) | None) -> (N, out_channels, H/s, W/s)``,
    s = ``output_stride`` (32: the paper's network)."""

    def __init__(self, width_mult: float, depth_mult: float, in_channels: int = 3,
                 film_dim: int | None = None, act: type[nn.Module] = nn.SiLU, output_stride: int = 32,
                 tap_stride: int = 8) -> None:
        super().__init__()
        if output_stride not in OUTPUT_STRIDES:
            raise ValueError(f"output_stride {output_stride} must be one of {OUTPUT_STRIDES}")
        specs = block_specs(width_mult, depth_mult, output_stride)
        self.stem = conv_bn_act(in_channels, specs[0].in_channels, 3, 2, act=act)
        self.blocks = nn.ModuleList(MBConv(spec, act) for spec in specs)
        self.films = (
            nn.ModuleList(FiLM(film_dim, spec.out_channels) for spec in specs) if film_dim else None
        )
        self.out_channels = round_channels(HEAD_CHANNELS, width_mult)
        self.head = conv_bn_act(specs[-1].out_channels, self.out_channels, 1, act=act)
        # ``forward_tap`` also returns the output of the last block at stride ``tap_stride`` (the
        # stem halves, then each stride-2 block): at 8 a map 4x finer than the head's at the
        # paper's stride. Finer than 8, the stride-8 map comes beside it, upsampled: the early
        # block knows where an edge is, the later one which thing it belongs to (an FPN's idea).
        self.tap_index = self._last_block_at(specs, tap_stride)
        self.tap_channels = specs[self.tap_index].out_channels
        self.coarse_index = None
        if tap_stride < 8:
            self.coarse_index = self._last_block_at(specs, 8)
            self.tap_channels += specs[self.coarse_index].out_channels
        self._init_weights()

    @staticmethod
    def _last_block_at(specs: list, at: int) -> int:
        stride, index = 2, 0
        for i, spec in enumerate(specs):
            stride *= spec.stride
            if stride <= at:
                index = i
        return index

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor | None = None) -> torch.Tensor:
        return self.forward_tap(x, cond)[0]

    def forward_tap(self, x: torch.Tensor, cond: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(the head's output, the stride-``tap_stride`` map (N, ``tap_channels``, H/s, W/s))."""
        x = self.stem(x)
        tap = x
        for i, block in enumerate(self.blocks):
            x = block(x)
            if self.films is not None:
                assert cond is not None, "a FiLM-conditioned EfficientNet needs cond"
                x = self.films[i](x, cond)
            if i == self.tap_index:
                tap = x
            if i == self.coarse_index:
                coarse = nn.functional.interpolate(x, size=tap.shape[-2:], mode="bilinear", align_corners=False)
                tap = torch.cat([tap, coarse], dim=1)
        return self.head(x), tap
