"""Generators G_T of the pix2pix translator: ResNet and U-Net, laid out as pix2pix lays them out.

The module trees repeat junyanz/pytorch-CycleGAN-and-pix2pix ``models/networks.py`` step for step
(``model.1`` is the first conv, ``model.10.conv_block.5`` the second conv of the first ResNet block,
...), so an upstream ``state_dict`` loads into them without renaming. PhotoSketch's layout, whose
ResNet blocks keep a ``Dropout(0)`` module, is renamed on import (see ``checkpoints.py``).

These modules are for training and reference: used in train mode they normalize with the
statistics of the whole batch, as ``nn.BatchNorm2d`` does. Inference with PhotoSketch's
per-image semantics is ``translator.py``'s job.

- ``resnet_9blocks`` / ``resnet_6blocks``: c7s1-ngf, two stride-2 downsamples, n ResNet blocks at
  4*ngf channels, two transposed-conv upsamples, c7s1-output_nc, Tanh.
- ``unet_256`` / ``unet_128``: 8 / 7 stride-2 downsamples to 1x1 with skip connections.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

# torch-free (a checkpoint's header is read without torch); re-exported here
from sketchify.translate.configs import NORMS, RESNET_BLOCKS, UNET_DOWNS, GeneratorConfig
from sketchify.translate.errors import TranslatorError

NormLayer = Callable[[int], nn.Module]


def norm_layer(norm: str) -> NormLayer:
    """The pix2pix ``get_norm_layer``: a constructor taking the channel count.

    ``batch``: BatchNorm2d with affine weight/bias and running stats; ``instance``: InstanceNorm2d
    without affine or running stats; ``none``: Identity (no parameters, indices unchanged).
    """
    if norm == "batch":
        return lambda c: nn.BatchNorm2d(c, affine=True)
    if norm == "instance":
        return lambda c: nn.InstanceNorm2d(c, affine=False, track_running_stats=False)
    if norm == "none":
        return lambda _c: nn.Identity()
    raise TranslatorError(f"norm must be one of {', '.join(NORMS)}, not {norm!r}")


def conv_bias(norm: str) -> bool:
    """Whether convs before a norm carry a bias: pix2pix gives them one only before InstanceNorm."""
    return norm == "instance"


class ResnetBlock(nn.Module):
    """x + (pad, conv3, norm, ReLU, [Dropout(0.5)], pad, conv3, norm)(x)."""

    def __init__(self, dim: int, norm: str, use_dropout: bool) -> None:
        super().__init__()
        make_norm, bias = norm_layer(norm), conv_bias(norm)
        layers: list[nn.Module] = [
            nn.ReflectionPad2d(1),
            nn.Conv2d(dim, dim, kernel_size=3, padding=0, bias=bias),
            make_norm(dim),
            nn.ReLU(True),
        ]
        if use_dropout:
            layers.append(nn.Dropout(0.5))
        layers += [
            nn.ReflectionPad2d(1),
            nn.Conv2d(dim, dim, kernel_size=3, padding=0, bias=bias),
            make_norm(dim),
        ]
        self.conv_block = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.conv_block(x)


class ResnetGenerator(nn.Module):
    """Johnson et al.'s transformation network as pix2pix builds it (reflection padding)."""

    n_downsampling = 2

    def __init__(
        self, input_nc: int, output_nc: int, ngf: int, norm: str, use_dropout: bool, n_blocks: int
    ) -> None:
        super().__init__()
        make_norm, bias = norm_layer(norm), conv_bias(norm)
        layers: list[nn.Module] = [
            nn.ReflectionPad2d(3),
            nn.Conv2d(input_nc, ngf, kernel_size=7, padding=0, bias=bias),
            make_norm(ngf),
            nn.ReLU(True),
        ]
        for i in range(self.n_downsampling):
            c = ngf * 2**i
            layers += [
                nn.Conv2d(c, 2 * c, kernel_size=3, stride=2, padding=1, bias=bias),
                make_norm(2 * c),
                nn.ReLU(True),
            ]
        dim = ngf * 2**self.n_downsampling
        layers += [ResnetBlock(dim, norm, use_dropout) for _ in range(n_blocks)]
        for i in range(self.n_downsampling):
            c = ngf * 2 ** (self.n_downsampling - i)
            layers += [
                nn.ConvTranspose2d(
                    c, c // 2, kernel_size=3, stride=2, padding=1, output_padding=1, bias=bias
                ),
                make_norm(c // 2),
                nn.ReLU(True),
            ]
        layers += [
            nn.ReflectionPad2d(3),
            nn.Conv2d(ngf, output_nc, kernel_size=7, padding=0),
            nn.Tanh(),
        ]
        self.model = nn.Sequential(*layers)

    def forward(
        self, x: torch.Tensor
    ) -> torch.Tensor:  # (B, input_nc, H, W) -> (B, output_nc, H, W)
        return self.model(x)


class UnetSkipConnectionBlock(nn.Module):
    """One U-Net level: x -> cat(x, up(sub(down(x)))), except the outermost, which has no skip.

    As in pix2pix, the down path starts with an in-place LeakyReLU, so the skip carries
    LeakyReLU(x), not x; inference reproduces that.
    """

    def __init__(
        self,
        outer_nc: int,
        inner_nc: int,
        norm: str,
        input_nc: int | None = None,
        submodule: nn.Module | None = None,
        outermost: bool = False,
        innermost: bool = False,
        use_dropout: bool = False,
    ) -> None:
        super().__init__()
        self.outermost = outermost
        make_norm, bias = norm_layer(norm), conv_bias(norm)
        input_nc = outer_nc if input_nc is None else input_nc
        downconv = nn.Conv2d(input_nc, inner_nc, kernel_size=4, stride=2, padding=1, bias=bias)
        downrelu = nn.LeakyReLU(0.2, True)
        uprelu = nn.ReLU(True)
        if outermost:
            assert submodule is not None
            upconv = nn.ConvTranspose2d(inner_nc * 2, outer_nc, kernel_size=4, stride=2, padding=1)
            layers = [downconv, submodule, uprelu, upconv, nn.Tanh()]
        elif innermost:
            upconv = nn.ConvTranspose2d(
                inner_nc, outer_nc, kernel_size=4, stride=2, padding=1, bias=bias
            )
            layers = [downrelu, downconv, uprelu, upconv, make_norm(outer_nc)]
        else:
            assert submodule is not None
            upconv = nn.ConvTranspose2d(
                inner_nc * 2, outer_nc, kernel_size=4, stride=2, padding=1, bias=bias
            )
            layers = [downrelu, downconv, make_norm(inner_nc), submodule, uprelu, upconv]
            layers.append(make_norm(outer_nc))
            if use_dropout:
                layers.append(nn.Dropout(0.5))
        self.model = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.outermost:
            return self.model(x)
        return torch.cat([x, self.model(x)], 1)


class UnetGenerator(nn.Module):
    """pix2pix U-Net: ``num_downs`` halvings, so a 2**num_downs input reaches 1x1 at the bottom."""

    def __init__(
        self, input_nc: int, output_nc: int, num_downs: int, ngf: int, norm: str, use_dropout: bool
    ) -> None:
        super().__init__()
        block = UnetSkipConnectionBlock(ngf * 8, ngf * 8, norm, innermost=True)
        for _ in range(num_downs - 5):
            block = UnetSkipConnectionBlock(
                ngf * 8, ngf * 8, norm, submodule=block, use_dropout=use_dropout
            )
        block = UnetSkipConnectionBlock(ngf * 4, ngf * 8, norm, submodule=block)
        block = UnetSkipConnectionBlock(ngf * 2, ngf * 4, norm, submodule=block)
        block = UnetSkipConnectionBlock(ngf, ngf * 2, norm, submodule=block)
        self.model = UnetSkipConnectionBlock(
            output_nc, ngf, norm, input_nc=input_nc, submodule=block, outermost=True
        )

    def forward(
        self, x: torch.Tensor
    ) -> torch.Tensor:  # (B, input_nc, H, W) -> (B, output_nc, H, W)
        return self.model(x)


def _resnet(cfg: GeneratorConfig) -> nn.Module:
    return ResnetGenerator(
        cfg.input_nc, cfg.output_nc, cfg.ngf, cfg.norm, cfg.use_dropout, RESNET_BLOCKS[cfg.arch]
    )


def _unet(cfg: GeneratorConfig) -> nn.Module:
    return UnetGenerator(
        cfg.input_nc, cfg.output_nc, UNET_DOWNS[cfg.arch], cfg.ngf, cfg.norm, cfg.use_dropout
    )


# The registry at the edge: arch name -> constructor.
GENERATORS: dict[str, Callable[[GeneratorConfig], nn.Module]] = {
    "resnet_9blocks": _resnet,
    "resnet_6blocks": _resnet,
    "unet_256": _unet,
    "unet_128": _unet,
}
assert set(GENERATORS) == set(RESNET_BLOCKS) | set(UNET_DOWNS), "configs.py names every arch"


def build_generator(cfg: GeneratorConfig) -> nn.Module:
    """A freshly built generator with pix2pix's init (conv ~ N(0, 0.02), norm weight ~ N(1, 0.02))."""
    net = GENERATORS[cfg.arch](cfg)
    net.apply(_init_normal)
    return net


def _init_normal(m: nn.Module) -> None:
    if isinstance(m, nn.Conv2d | nn.ConvTranspose2d):
        nn.init.normal_(m.weight, 0.0, 0.02)
        if m.bias is not None:
            nn.init.zeros_(m.bias)
    elif isinstance(m, nn.BatchNorm2d):
        nn.init.normal_(m.weight, 1.0, 0.02)
        nn.init.zeros_(m.bias)
