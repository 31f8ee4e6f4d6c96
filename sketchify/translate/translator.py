"""The translator T at inference: images -> line sketches, with PhotoSketch's semantics, fast.

PhotoSketch's test script never calls ``.eval()``, so every BatchNorm runs in train mode on a
batch of one: each image is normalized with its own per-channel mean and biased variance over
(H, W), then BN's affine weight and bias apply; running statistics play no part. That is instance
normalization with BN's affine and eps. We compute exactly that, per sample, for any batch size
(never batch statistics), as one fused op (``group_norm`` with one group per channel), followed
by an in-place ReLU where the network has one.

Pipeline per image (PhotoSketch ``TestDirDataset`` + ``write_image``):
RGB uint8 -> PIL-bicubic resize to load_size x load_size -> /255, -0.5, /0.5 -> generator ->
channel 0 -> (y + 1) / 2 * 255 -> uint8 by truncation (numpy ``astype``, as upstream) ->
PIL-bicubic resize back to the input size.

Speed: ``inference_mode``, channels_last bf16 weights and activations (statistics in fp32) on
CPUs with AMX or AVX512-BF16 and on CUDA, all cores (``auto``: the one decision of
``hardware.auto_compute``, shared with relabel, finetune-gan and train-policy). Precision
``fast`` (what ``auto`` picks on CPUs without fast bf16) stays in fp32 but runs the stride-1 3x3
convs -- ~89% of a ResNet generator's FLOPs -- as Winograd F(8x8, 3x3) (``winograd.py``): 5.8x
fewer multiplies there, outputs a few thousandths of a gray level from ``fp32`` on average; it runs
channels-last throughout, as bf16 does (oneDNN's NHWC kernels are faster on every layer). ``fp32``
is the exact path, conv for conv and NCHW as PhotoSketch runs it. On
CPU the network runs image by image inside a batch: at 256x256 one image already gives every conv
>= 4096 GEMM rows, and multi-threaded norm reductions split their rows by batch size, so only a
per-image forward makes each output bit-identical to what the image gets alone. The cores take
one image each, on one thread each (``_forward_each``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from sketchify.hardware import cpu_features, resolve_translator_precision
from sketchify.pools import usable_cores as available_cores  # translate's name for it
from sketchify.translate.backends.engine import (
    ResnetEngine,
    as_rgb,
    normalized,
    sketch,
    supports,
    to_uint8,
)
from sketchify.translate.backends.native import Kernels, kernels
from sketchify.translate.backends.trunk import FusedResnetTrunk, NativeNorm, fusable
from sketchify.translate.backends.winograd import DEFAULT_TILE, TapConv, WinogradConv3x3
from sketchify.translate.checkpoints import TranslatorCheckpoint, load_translator
from sketchify.translate.configs import DEFAULT_CHECKPOINT, TranslatorConfig, translatable
from sketchify.translate.errors import TranslatorError
from sketchify.translate.generators import GeneratorConfig, ResnetBlock, UnetSkipConnectionBlock
from sketchify.translate.resample import pass_order, resize_bicubic

Step = Callable[[torch.Tensor], torch.Tensor]


# ---------------------------------------------------------------------------- hardware


def cpu_has_fast_bf16() -> bool:
    """AMX or AVX512-BF16: where oneDNN runs bf16 convs natively (elsewhere bf16 is emulated)."""
    return cpu_features().fast_bf16


def resolve_precision(precision: str, device: torch.device) -> str:
    """The translator's spelling of the one ``auto`` decision (``hardware.auto_compute``)."""
    try:
        return resolve_translator_precision(precision, str(device))
    except ValueError as err:
        raise TranslatorError(str(err)) from err


# ---------------------------------------------------------------------------- fused network


class _Conv:
    """conv2d / conv_transpose2d with weights cast once to the compute dtype and layout."""

    def __init__(
        self,
        m: nn.Conv2d | nn.ConvTranspose2d,
        dtype: torch.dtype,
        device: torch.device,
        channels_last: bool = True,
    ):
        self.transposed = isinstance(m, nn.ConvTranspose2d)
        layout = torch.channels_last if channels_last else torch.contiguous_format
        self.weight = m.weight.detach().to(device, dtype).contiguous(memory_format=layout)
        self.bias = None if m.bias is None else m.bias.detach().to(device, dtype)
        self.stride, self.padding = m.stride, m.padding
        self.output_padding = m.output_padding if self.transposed else None
        if isinstance(m.padding, str) or m.padding_mode != "zeros":
            raise TranslatorError(f"unsupported conv padding {m.padding!r}/{m.padding_mode!r}")

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        if x.dtype != self.weight.dtype:
            x = x.to(self.weight.dtype)
        if self.transposed:
            return F.conv_transpose2d(
                x, self.weight, self.bias, self.stride, self.padding, self.output_padding
            )
        return F.conv2d(x, self.weight, self.bias, self.stride, self.padding)


class _SampleNorm:
    """Per-sample, per-channel normalization over (H, W), biased variance, then BN's affine.

    ``group_norm`` with one group per channel is exactly that, in one pass over the statistics
    and one over the output; on CPU it takes bf16 input with fp32 weights and accumulates in fp32.
    """

    def __init__(self, m: nn.Module, relu: bool, device: torch.device):
        affine = getattr(m, "weight", None) is not None
        self.weight = m.weight.detach().to(device, torch.float32) if affine else None
        self.bias = m.bias.detach().to(device, torch.float32) if affine else None
        self.eps = float(m.eps)
        self.relu = relu

    def __call__(self, x: torch.Tensor) -> torch.Tensor:  # (B, C, H, W)
        if x.device.type != "cpu" and x.dtype != torch.float32:
            x = x.float()  # CUDA group_norm wants one dtype; stats in fp32 either way
        y = F.group_norm(x, x.shape[1], self.weight, self.bias, self.eps)
        return y.relu_() if self.relu else y


def _pad(p: int) -> Step:
    return lambda x: F.pad(x, (p, p, p, p), mode="reflect")


def _residual(steps: list[Step]) -> Step:
    def run(x: torch.Tensor) -> torch.Tensor:
        return _run(steps, x).add_(x)  # the block's last op is a norm: a fresh tensor

    return run


def _skip(steps: list[Step]) -> Step:
    """pix2pix U-Net level: the in-place LeakyReLU at its start also changes the skipped x."""

    def run(x: torch.Tensor) -> torch.Tensor:
        x = steps[0](x)
        return torch.cat([x, _run(steps[1:], x)], 1)

    return run


def _run(steps: list[Step], x: torch.Tensor) -> torch.Tensor:
    for step in steps:
        x = step(x)
    return x


def _winograd_ok(m: nn.Module) -> bool:
    """A plain stride-1 3x3 conv without padding of its own (pix2pix pads it by reflection)."""
    return (
        type(m) is nn.Conv2d
        and m.kernel_size == (3, 3)
        and m.stride == (1, 1)
        and m.dilation == (1, 1)
        and m.groups == 1
        and m.padding == (0, 0)
    )


def _tapconv_ok(m: nn.Module | None) -> bool:
    """A stride-1 unpadded conv with at most 4 outputs (pix2pix's last 7x7 conv, ngf -> 1)."""
    return (
        type(m) is nn.Conv2d
        and m.out_channels <= 4
        and m.stride == (1, 1)
        and m.dilation == (1, 1)
        and m.groups == 1
        and m.padding == (0, 0)
    )


def _channels_last(dtype: torch.dtype, winograd: bool) -> bool:
    """Every precision but the exact ``fp32`` runs channels-last (NHWC)."""
    return winograd or dtype != torch.float32


def compile_generator(
    net: nn.Module,
    dtype: torch.dtype,
    device: torch.device,
    winograd: bool = False,
    native: Kernels | None = None,
) -> list[Step]:
    """The generator's module tree as a flat list of fused inference steps (sharing nothing).

    ``winograd``: run stride-1 3x3 convs as Winograd F(8x8, 3x3) and convs with a few outputs
    as tap GEMMs (``winograd.py``); fp32 only. ``native``: with ``winograd`` on CPU, each run of
    residual blocks becomes one ``FusedResnetTrunk`` on these kernels (``trunk.py``).
    """
    children = list(net.children())
    if len(children) != 1:
        raise TranslatorError(f"unexpected generator layout {type(net).__name__}")
    if not (winograd and device.type == "cpu"):
        native = None
    return _compile(
        list(children[0].children()) if isinstance(children[0], nn.Sequential) else children,
        dtype,
        device,
        winograd,
        native,
    )


def _compile(
    modules: Sequence[nn.Module],
    dtype: torch.dtype,
    device: torch.device,
    winograd: bool,
    native: Kernels | None = None,
) -> list[Step]:
    steps: list[Step] = []
    i = 0
    while i < len(modules):
        m = modules[i]
        nxt = modules[i + 1] if i + 1 < len(modules) else None
        if native is not None and fusable(m, native.width):
            run = 1
            while i + run < len(modules) and fusable(modules[i + run], native.width):
                run += 1
            steps.append(FusedResnetTrunk(list(modules[i : i + run]), native))
            i += run
            continue
        if native is not None and isinstance(m, nn.ReflectionPad2d) and _tapconv_ok(nxt):
            p = int(m.padding[0])  # folded into the tap conv's shifted adds
            if tuple(m.padding) == (p, p, p, p) and nxt.kernel_size[0] - 1 >= p:
                steps.append(TapConv(nxt.weight.to(device, dtype), nxt.bias, p, native))
                i += 2
                continue
        if isinstance(m, nn.ReflectionPad2d):
            steps.append(_pad(int(m.padding[0])))
        elif winograd and _winograd_ok(m):
            steps.append(WinogradConv3x3(m.weight.to(device, dtype), m.bias))
        elif winograd and _tapconv_ok(m):
            steps.append(TapConv(m.weight.to(device, dtype), m.bias))
        elif isinstance(m, nn.Conv2d | nn.ConvTranspose2d):
            # fp32 stays NCHW, as PhotoSketch runs (oneDNN's NCHW and NHWC kernels sum in
            # different orders); fast and bf16 run channels-last, where oneDNN's convs, transposed
            # convs, group_norm and reflection padding are all faster (1.1-3x, measured one by one)
            steps.append(_Conv(m, dtype, device, channels_last=_channels_last(dtype, winograd)))
        elif isinstance(m, nn.BatchNorm2d | nn.InstanceNorm2d):
            fuse = isinstance(nxt, nn.ReLU)
            norm = _SampleNorm(m, fuse, device)
            after_conv = i > 0 and isinstance(modules[i - 1], nn.Conv2d | nn.ConvTranspose2d)
            if native is not None and after_conv:  # in place: the conv's output is its alone
                norm = NativeNorm(m, fuse, native, fallback=norm)
            steps.append(norm)
            i += fuse
        elif isinstance(m, nn.Identity | nn.Dropout):
            pass  # norm "none"; dropout is off at inference (PhotoSketch's is Dropout(0))
        elif isinstance(m, nn.ReLU):
            steps.append(lambda x: x.relu_())
        elif isinstance(m, nn.LeakyReLU):
            slope = float(m.negative_slope)
            steps.append(lambda x, s=slope: F.leaky_relu_(x, s))
        elif isinstance(m, nn.Tanh):
            steps.append(torch.tanh)
        elif isinstance(m, ResnetBlock):
            steps.append(_residual(_compile(list(m.conv_block), dtype, device, winograd)))
        elif isinstance(m, UnetSkipConnectionBlock):
            inner = _compile(list(m.model), dtype, device, winograd, native)
            steps.extend(inner) if m.outermost else steps.append(_skip(inner))
        elif isinstance(m, nn.Sequential):
            steps.extend(_compile(list(m), dtype, device, winograd, native))
        else:
            raise TranslatorError(f"cannot run module {type(m).__name__} at inference")
        i += 1
    return steps


# ---------------------------------------------------------------------------- translator


class Translator:
    """Images -> line sketches (uint8 gray, black strokes on white) at the inputs' sizes."""

    def __init__(
        self,
        checkpoint: TranslatorCheckpoint,
        precision: str = "auto",
        device: str | torch.device = "cpu",
        batch_size: int = 8,
        num_threads: int | None = None,
        per_image_forward: bool | None = None,
        native_kernels: bool = True,
    ) -> None:
        if batch_size < 1:
            raise TranslatorError(f"batch_size must be >= 1, not {batch_size}")
        refused = translatable(checkpoint.generator, checkpoint.preprocess.load_size)
        if refused:
            raise TranslatorError(f"{checkpoint.path}: {refused}")
        self.checkpoint = checkpoint
        self.device = torch.device(device)
        self.precision = resolve_precision(precision, self.device)
        self.batch_size = batch_size
        self.per_image_forward = (
            self.device.type == "cpu" if per_image_forward is None else per_image_forward
        )
        self.threads = num_threads or available_cores()
        self._pool: ThreadPoolExecutor | None = None
        if self.device.type == "cpu":
            torch.set_num_threads(self.threads)
        self.dtype = torch.bfloat16 if self.precision == "bf16" else torch.float32
        fast_cpu = self.precision == "fast" and self.device.type == "cpu"
        # native_kernels=False: plain torch (``--backend torch``), the reference the others match
        self.native = kernels(DEFAULT_TILE) if fast_cpu and native_kernels else None
        # every layer on the native kernels where they can run this generator (engine.py; the
        # same bits as NativeTranslator, which runs it without torch), else the torch steps
        self._engine = None
        if self.native is not None and supports(checkpoint.generator, self.native) is None:
            state = {k: v.detach().cpu().numpy() for k, v in checkpoint.state_dict.items()}
            self._engine = ResnetEngine(state, checkpoint.generator, self.native, checkpoint.path)
            self._steps: list[Step] = []
            return
        with torch.inference_mode():
            self._steps = compile_generator(
                checkpoint.build(copy=False),
                self.dtype,
                self.device,
                winograd=self.precision == "fast",
                native=self.native,
            )

    @classmethod
    def load(
        cls,
        path: str | Path | None = None,
        precision: str = "auto",
        device: str | torch.device = "cpu",
        batch_size: int = 8,
        num_threads: int | None = None,
        config: GeneratorConfig | None = None,
        per_image_forward: bool | None = None,
        resize: str | None = None,
        native_kernels: bool = True,
    ) -> Translator:
        """Load ours (.safetensors) or a legacy .pth; ``path=None`` is the bundled default.

        ``resize`` overrides the checkpoint's resampling (``bicubic`` | ``bicubic-pillow12``);
        ``native_kernels=False`` keeps ``fast`` on plain torch (``backends.load_backend``).
        """
        if path is None:
            if not DEFAULT_CHECKPOINT.is_file():
                raise TranslatorError(
                    f"{DEFAULT_CHECKPOINT}: no bundled default translator in this install; "
                    "pass --translator CKPT (ours or PhotoSketch's latest_net_G.pth)"
                )
            path = DEFAULT_CHECKPOINT
        ckpt = load_translator(path, config)
        if resize is not None:
            try:
                preprocess = dataclasses.replace(ckpt.preprocess, resize=resize)
            except TranslatorError as err:
                raise TranslatorError(f"--resize: {err}") from err
            ckpt = dataclasses.replace(ckpt, preprocess=preprocess)
        return cls(ckpt, precision, device, batch_size, num_threads, per_image_forward,
                   native_kernels)

    @property
    def sha256(self) -> str:
        return self.checkpoint.sha256

    @property
    def config(self) -> TranslatorConfig:
        cfg = self.checkpoint.config()
        cfg["inference"] = {"precision": self.precision, "device": str(self.device)}
        return cfg

    @property
    def kernels(self) -> str:
        """What runs the ``fast`` path: ``engine`` (every layer on the native kernels,
        ``engine.py``), ``native`` (the trunk on them, torch's convs around it: a generator the
        engine does not run) or ``torch``. They round differently; ``translate`` records it in
        each sketch's provenance. Machine-given like the BLAS, so not part of ``config``, which
        relabel's manifest predicts from the checkpoint's header alone."""
        if self._engine is not None:
            return "engine"
        return "native" if self.native is not None else "torch"

    @property
    def load_size(self) -> int:
        return self.checkpoint.preprocess.load_size

    def translate(self, images: Sequence[np.ndarray]) -> list[np.ndarray]:
        """uint8 (H, W, 3) RGB images (gray (H, W) and RGBA accepted) -> uint8 (H, W) sketches."""
        out: list[np.ndarray] = []
        for start in range(0, len(images), self.batch_size):
            out.extend(self._translate_batch(images[start : start + self.batch_size], start))
        return out

    def _translate_batch(self, images: Sequence[np.ndarray], offset: int) -> list[np.ndarray]:
        rgb = [as_rgb(img, offset + i) for i, img in enumerate(images)]
        size, order = self.load_size, pass_order(self.checkpoint.preprocess.resize)
        if self._engine is not None:  # each image through in one go on a worker (engine.py)
            return self._map(lambda img: sketch(self._engine, img, size, order), rgb)
        # (B, S, S, 3) uint8; resizes are integer-exact, so running them on the cores is free
        batch = np.stack(self._map(lambda img: resize_bicubic(img, size, size, order), rgb))
        sketches = self.forward_uint8(batch)  # (B, S, S) uint8
        pairs = list(zip(sketches, rgb, strict=True))
        return self._map(
            lambda p: resize_bicubic(p[0], p[1].shape[1], p[1].shape[0], order), pairs
        )

    def _map(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> list[Any]:
        """``[fn(x) for x in items]``, on the CPU workers when there are several."""
        if self.device.type != "cpu" or self.threads == 1 or len(items) < 2:
            return [fn(x) for x in items]
        try:
            return list(self._workers().map(fn, items))
        finally:
            torch.set_num_threads(self.threads)  # resize_bicubic sets it per call; restore

    def _workers(self) -> ThreadPoolExecutor:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="translate")
        return self._pool

    def forward_uint8(self, batch: np.ndarray) -> np.ndarray:
        """(B, S, S, 3) uint8 at load size -> (B, S, S) uint8 sketches at load size."""
        if self._engine is not None:  # numpy in and out, as NativeTranslator (the same bits)
            return np.stack(self._map(self._engine_one, list(batch)))
        with torch.inference_mode():
            x = torch.from_numpy(batch).to(self.device)
            # torchvision ToTensor + Normalize(0.5, 0.5), same float32 ops in the same order
            x = (
                x.float().div_(255).sub_(0.5).div_(0.5).permute(0, 3, 1, 2)
            )  # (B, 3, S, S) channels_last
            y = self._forward_each(x) if self.per_image_forward else self._forward(x)
            y = y[:, 0].float()  # (B, S, S)
            # upstream: (y + 1) / 2.0 * 255.0 then astype(uint8), i.e. truncation toward zero
            return y.add_(1).div_(2.0).mul_(255.0).to(torch.uint8).cpu().numpy()

    def _engine_one(self, image: np.ndarray) -> np.ndarray:
        return to_uint8(self._engine.forward(normalized(image))[0])

    def _forward_each(self, x: torch.Tensor) -> torch.Tensor:  # (B, 3, S, S) -> (B, out, S, S)
        """Image by image; on a multi-core CPU, one image per core, each on one thread.

        Threads inside one image's ops synchronize at every op (~100 per image) and degrade badly
        on a loaded machine; whole images in parallel do not. Every image always runs on one
        thread, so what it gets does not depend on the batch or the core count.
        """
        images = [x[i : i + 1] for i in range(x.shape[0])]
        if self.device.type != "cpu" or self.threads == 1:
            return torch.cat([self._forward(im) for im in images])
        try:
            return torch.cat(list(self._workers().map(self._forward_alone, images)))
        finally:
            torch.set_num_threads(self.threads)  # BLAS's count is process-wide: restore it

    def _forward_alone(self, x: torch.Tensor) -> torch.Tensor:
        torch.set_num_threads(1)  # this worker's OpenMP ops and BLAS (restored by the caller)
        with torch.inference_mode():  # thread-local: enter it in the worker
            return self._forward(x)

    def _forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, 3, S, S) -> (B, output_nc, S, S)
        x = x.to(self.dtype)
        if not _channels_last(self.dtype, self.precision == "fast"):
            x = x.contiguous()  # NCHW throughout (see _compile)
        return _run(self._steps, x)
