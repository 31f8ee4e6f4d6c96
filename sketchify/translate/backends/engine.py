"""The ``fast`` path's whole ResNet generator on the native kernels, in numpy, without torch.

Every layer of a pix2pix ResNet generator runs on ``native.py``'s kernels here: the 7x7 and
stride-2 convs and each output phase of the stride-2 transposed convs as direct convs
(``conv_taps``: register tiles over all taps and input channels), the trunk's stride-1 3x3 convs
as Winograd F(8x8, 3x3) with their norms fused (``Trunk``), the per-sample norms in place, the
last 7x7 conv with its reflection padding folded in (``conv_few``). Activations are NHWC fp32
maps written straight into the padded buffers the next conv reads (zero borders for the strided
and transposed convs, reflected ones for the trunk), one image on one thread, each thread with
its own buffers, kept for the next image of that size.

Why no torch: its import is ~1 s, a tenth of a 64-image ``sketchify translate``, and with it
gone the command starts in ~0.45 s (``NativeTranslator``; measured). ``Translator`` runs the same
``ResnetEngine`` for ``fast`` on CPU, so both give the same bits.

PhotoSketch semantics as ``translator.py`` states them: each norm is the image's own
per-channel mean and biased variance, then BN's affine (eps 1e-5, as ``generators.py`` builds
its norms).
"""

from __future__ import annotations

import mmap
import threading
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from sketchify.pools import usable_cores
from sketchify.translate.backends.native import Kernels, kernels
from sketchify.translate.backends.toomcook import DEFAULT_TILE, matrices
from sketchify.translate.configs import (
    DEFAULT_CHECKPOINT,
    RESNET_BLOCKS,
    GeneratorConfig,
    PreprocessConfig,
    TranslatorConfig,
    translatable,
    translator_config,
)
from sketchify.translate.errors import TranslatorError
from sketchify.translate.layouts import (
    NORM_STATS,
    _is_norm_stat,
    _normalize_keys,
    infer_generator_config,
)
from sketchify.translate.resample import pass_order, resize_bicubic


def per_thread(local: threading.local, key: Any, make: Callable[[], Any]) -> Any:
    """``make()``, kept in ``local`` for the calling thread while ``key`` (the map's size) stays
    the same: work buffers reused image after image, never shared between worker threads."""
    cached = getattr(local, "kept", None)
    if cached is None or cached[0] != key:
        local.kept = cached = (key, make())
    return cached[1]


def _zeros(shape: tuple[int, ...]) -> np.ndarray:
    """A zeroed fp32 array on its own anonymous mapping (4 KB pages). numpy asks for huge pages
    for arrays of 4 MB and more (madvise), and here the kernel's compaction for them made first
    touching the ~470 MB of a resnet_9blocks' Winograd filters take 1.1 s against 0.19 s on
    plain pages (measured on this VM); a fresh mapping is zero already, no pass to fill it."""
    count = int(np.prod(shape))
    private = getattr(mmap, "MAP_PRIVATE", 0) | getattr(mmap, "MAP_ANONYMOUS", 0)
    if private:  # private pages: a shared anonymous map faults through shmem, slower (perf)
        buf = mmap.mmap(-1, max(4 * count, 1), flags=private)
    else:
        buf = mmap.mmap(-1, max(4 * count, 1))
    return np.frombuffer(buf, np.float32, count).reshape(shape)


# ---------------------------------------------------------------------------- weights


@dataclass(frozen=True)
class Norm:
    """A per-sample norm's constants: affine weight and bias (None: not affine) and eps."""

    weight: np.ndarray | None  # float64
    bias: np.ndarray | None
    eps: float

    def affine(self, stats: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
        """(scale, shift) fp32 with norm(y) = y * scale + shift, from the kernels' shifted sums."""
        pivot, s1, s2 = stats
        mean1 = s1 / count
        var = np.maximum(s2 / count - mean1 * mean1, 0.0)  # biased, as batch-of-one BN
        scale = 1.0 / np.sqrt(var + self.eps)
        if self.weight is not None:
            scale = scale * self.weight
        shift = -(pivot + mean1) * scale
        if self.bias is not None:
            shift = shift + self.bias
        return np.ascontiguousarray(scale, np.float32), np.ascontiguousarray(shift, np.float32)


def winograd_filters(weight: np.ndarray, k: Kernels, panel: int | None) -> np.ndarray:
    """U = G w G^T for F(m x m, 3 x 3) (``k.m``): (Cout, Cin, 3, 3) -> (n*n, Cin, Cout), or with
    ``panel`` each point's (Cin, Cout) in panels of ``panel`` columns, (n*n, Cout/panel, Cin,
    panel), the layout ``gemm_points`` streams. In float64, rounded once to fp32, on the native
    kernels (numpy's float64 products took ~0.1 s a conv; this writes each filter once)."""
    _, g, _ = matrices(k.m)
    cout, cin = weight.shape[:2]
    panel = panel or cout
    if cout % panel:
        raise ValueError(f"{cout} output channels are not panels of {panel}")
    w = np.ascontiguousarray(weight.transpose(1, 2, 3, 0), np.float32)  # (Cin, 3, 3, Cout)
    g = np.ascontiguousarray(g, np.float64)
    u = _zeros((k.n * k.n, cout // panel, cin, panel))
    if not k.winograd_filters(w=w, cin=cin, cout=cout, panel=panel, g=g, u=u):
        raise MemoryError(f"no {24 * cin * cout} bytes of scratch for a conv's Winograd filters")
    return u if panel != cout else u.reshape(k.n * k.n, cin, cout)


def _panels(taps: np.ndarray, nr: int, vw: int) -> np.ndarray:
    """(ntaps, Cin, Cout) -> conv_taps' packed weights: Cout/nr panels of (ntaps*Cin, nr), then
    the VW columns left over as one (ntaps*Cin, VW) panel."""
    t, cin, cout = taps.shape
    if cout % vw:
        raise ValueError(f"{cout} output channels are not vectors of {vw}")
    k = taps.reshape(t * cin, cout)
    full = cout // nr * nr
    parts = [k[:, j : j + nr] for j in range(0, full, nr)] + ([k[:, full:]] if full < cout else [])
    return np.ascontiguousarray(np.concatenate([p.ravel() for p in parts]), np.float32)


class _Direct:
    """A conv run by ``conv_taps``: per output phase its taps and packed weights, and the bias.

    A phase's taps that are neighbouring pixels of one input row (a kernel row's, in (a, b)
    order) merge into one tap of that many pixels' floats (NHWC pixels are contiguous): 7 taps of
    21 floats for the first 7x7 conv instead of 49 of 3, the same products summed in the same
    order, so the same bits."""

    def __init__(self, phases: list[tuple[list[tuple[int, int]], np.ndarray]], cin: int,
                 cout: int, bias: np.ndarray | None, k: Kernels) -> None:  # fmt: skip
        nr = 2 * k.width
        self.cin, self.cout, self.k = cin, cout, k
        self.bias = None if bias is None else np.ascontiguousarray(bias, np.float32)
        self.taps: list[list[tuple[int, int]]] = []  # per phase: each merged tap's (dy, dx)
        runs = []
        for offsets, _ in phases:
            run = _run(offsets)
            self.taps.append(offsets[::run])
            runs.append(run)
        self.packed = [_panels(w, nr, k.width) for _, w in phases]  # (t, ci) order: unchanged
        self._ntaps = np.array([len(t) for t in self.taps], np.int64)
        self._cins = np.array([run * cin for run in runs], np.int64)
        self._offsets: dict[int, np.ndarray] = {}  # per input row stride

    def run(self, x: np.ndarray, at: int, sxh: int, step: int, y: np.ndarray,
            bases: Sequence[int], syh: int, syw: int, oh: int, ow: int) -> None:  # fmt: skip
        """Output pixel (i, j) of each phase from input pixel (i*step, j*step) of the map at
        float ``at`` of x, row stride sxh floats (pixels of cin floats), into y from float
        bases[phase], row stride syh, pixel stride syw."""
        off = self._offsets.get(sxh)
        if off is None:
            flat = [dy * sxh + dx * self.cin for taps in self.taps for dy, dx in taps]
            off = self._offsets[sxh] = np.array(flat, np.int64)
        self.k.conv_taps(x=x, x_at=at, sxh=step * sxh, sxw=step * self.cin, ntaps=self._ntaps,
                         off=off, cins=self._cins, weights=self.packed, cout=self.cout,
                         bias=self.bias, y=y, ybase=np.array(bases, np.int64), syh=syh, syw=syw,
                         oh=oh, ow=ow)  # fmt: skip


def _run(offsets: list[tuple[int, int]]) -> int:
    """The length of the runs of neighbouring pixels (same dy, dx + 1) the taps split into, all
    of one length; 1 where they do not."""
    first = 1
    while first < len(offsets) and offsets[first] == (offsets[0][0], offsets[0][1] + first):
        first += 1
    if len(offsets) % first:
        return 1
    for i in range(0, len(offsets), first):
        dy, dx = offsets[i]
        if offsets[i : i + first] != [(dy, dx + j) for j in range(first)]:
            return 1
    return first


def _conv(w: np.ndarray, b: np.ndarray | None, k: Kernels) -> _Direct:
    """Conv2d weights (Cout, Cin, kh, kw): every tap, in (a, b) order, as one phase."""
    cout, cin, kh, kw = w.shape
    taps = w.transpose(2, 3, 1, 0).reshape(kh * kw, cin, cout)
    return _Direct([([(a, c) for a in range(kh) for c in range(kw)], taps)], cin, cout, b, k)


def _conv_transpose(w: np.ndarray, b: np.ndarray | None, k: Kernels) -> _Direct:
    """ConvTranspose2d(k=3, stride 2, padding 1, output_padding 1) weights (Cin, Cout, 3, 3) as
    four phases: output (2t + py, 2u + px) = sum of input (t + dy, u + dx) times w[:, :, ky, kx]
    over the phase's taps (even outputs take tap 1, odd ones taps 2 at +0 and 0 at +1)."""
    cin, cout = w.shape[:2]
    per_axis = {0: [(0, 1)], 1: [(0, 2), (1, 0)]}  # phase -> [(input offset, kernel index)]
    phases = []
    for py in (0, 1):
        for px in (0, 1):
            pairs = [(dy, ky, dx, kx) for dy, ky in per_axis[py] for dx, kx in per_axis[px]]
            taps = np.stack([w[:, :, ky, kx] for _, ky, _, kx in pairs])  # (ntaps, Cin, Cout)
            phases.append(([(dy, dx) for dy, _, dx, _ in pairs], taps))
    return _Direct(phases, cin, cout, b, k)


# ---------------------------------------------------------------------------- the trunk


@dataclass(frozen=True)
class TrunkConv:
    """A trunk conv's Winograd filters (``winograd_filters``) and bias (fp32)."""

    u: np.ndarray
    bias: np.ndarray | None


@dataclass(frozen=True)
class TrunkBlock:
    conv1: TrunkConv
    norm1: Norm
    conv2: TrunkConv
    norm2: Norm


class Trunk:
    """n residual blocks ``x + norm(conv(pad(relu(norm(conv(pad(x)))))))`` on one (H, W, C) map,
    in place in its reflection-padded buffer (``run``).

    Conv 1's outputs go straight into the interior of a second padded buffer with their norm's
    statistics gathered on the way out; the norm's affine and the ReLU apply as conv 2 reads its
    tiles (reflection padding commutes with both); conv 2's normalized outputs are added into the
    block's input buffer, which is re-padded in place for the next block. ``gemms(v, u, prod,
    tiles, c)``: who runs the Winograd GEMMs where the filters are not in ``kernels.panel``
    panels (torch's bmm, from ``trunk.py``)."""

    def __init__(self, blocks: Sequence[TrunkBlock], kernels: Kernels, panel: int | None,
                 gemms=None) -> None:  # fmt: skip
        if panel is None and gemms is None:
            raise ValueError("a trunk whose filters are not in panels needs its gemms")
        self.blocks, self.k, self.panel, self._gemms = list(blocks), kernels, panel, gemms
        self._local = threading.local()

    def run(self, p: np.ndarray) -> None:
        """p: (H+2, W+2, C) fp32, the interior set; leaves the trunk's output in the interior
        (and the borders reflected)."""
        k, m = self.k, self.k.m
        hp, wp, c = p.shape
        h, w = hp - 2, wp - 2
        th, tw = -(-h // m), -(-w // m)
        t = th * tw
        row, px = wp * c, c  # strides of a padded buffer, in floats
        q, z, v, prod = self._buffers(h, w, c, t)
        stats = np.zeros((3, c))
        pad = {"hp": hp, "wp": wp, "sph": row, "spw": px, "c": c}
        tiles = {"h": hp, "w": wp, "sxh": row, "sxw": px, "c": c, "th": th, "tw": tw, "v": v}
        k.reflect1(p=p, **pad)
        interior = row + px  # pixel (1, 1) of a padded buffer, in floats
        for blk in self.blocks:
            k.wino_in(x=p, **tiles)
            self._gemm(v, blk.conv1.u, prod, t, c)
            stats[:] = 0.0
            k.wino_out(p=prod, th=th, tw=tw, c=c, bias=blk.conv1.bias, y=q, y_at=interior, oh=h,
                       ow=w, syh=row, syw=px, stats=stats)  # fmt: skip
            k.reflect1(p=q, **pad)
            scale, shift = blk.norm1.affine(stats, h * w)
            k.wino_in(x=q, **tiles, scale=scale, shift=shift, relu=True)
            self._gemm(v, blk.conv2.u, prod, t, c)
            stats[:] = 0.0
            k.wino_out(p=prod, th=th, tw=tw, c=c, bias=blk.conv2.bias, y=z, oh=h, ow=w,
                       syh=w * c, syw=c, stats=stats)  # fmt: skip
            scale, shift = blk.norm2.affine(stats, h * w)
            k.residual(x=p, x_at=interior, sxh=row, sxw=px, z=z, szh=w * c, szw=c, h=h, w=w, c=c,
                       scale=scale, shift=shift)  # fmt: skip
            k.reflect1(p=p, **pad)

    def _gemm(self, v: np.ndarray, u: np.ndarray, prod: np.ndarray, t: int, c: int) -> None:
        """prod[:, a] = v[:, a] @ u[a] for every point a: each point's (T, C) matrix is read
        from the tile-major buffer with a row stride."""
        if self.panel is None:
            self._gemms(v, u, prod, t, c)
            return
        points = v.shape[1]
        self.k.gemm_points(a=v, sa=c, lda=points * c, b=u, sb=c * c, c=prod, sc=c,
                           ldc=points * c, points=points, rows=t, cols=c, depth=c)  # fmt: skip

    def _buffers(self, h: int, w: int, c: int, t: int) -> tuple[np.ndarray, ...]:
        """This thread's work buffers for an (h, w, c) map, kept for the next image of that size
        (fresh ones are ~26 MB of new pages per image at 256 channels, each faulted in and
        zeroed by the kernel: reusing them is ~1% less time per image, measured)."""
        n = self.k.n
        return per_thread(self._local, (h, w, c, t), lambda: (
            _zeros((h + 2, w + 2, c)),  # q: conv 1's raw output, padded
            _zeros((h, w, c)),  # z: conv 2's raw output
            # tile-major (T, n*n, C): the kernels read and write a tile's points as a block
            _zeros((t, n * n, c)),  # v: the transformed tiles
            _zeros((t, n * n, c)),  # prod: the GEMMs' products
        ))  # fmt: skip


# ---------------------------------------------------------------------------- the network


def supports(config: GeneratorConfig, k: Kernels | None) -> str | None:
    """Why ``ResnetEngine`` cannot run this generator on these kernels, or None when it can."""
    if k is None:
        return "no native kernels (SKETCHIFY_NATIVE=0, or no C compiler)"
    if config.arch not in RESNET_BLOCKS:
        return f"{config.arch} is not a ResNet generator"
    if config.norm not in ("batch", "instance"):
        return f"norm {config.norm!r}: the engine runs per-sample norms only"
    if k.m != DEFAULT_TILE:
        return f"kernels for F({k.m}) where the trunk uses F({DEFAULT_TILE})"
    nr = 2 * k.width
    if config.ngf % k.width:
        return f"ngf {config.ngf} is not a multiple of the kernels' {k.width}-float vectors"
    if (4 * config.ngf) % nr or k.panel is None:
        return f"trunk channels {4 * config.ngf} do not fill the GEMM panels of {nr}"
    return None


class ResnetEngine:
    """A pix2pix ResNet generator (``configs.RESNET_BLOCKS``, per-sample norms) on the native
    kernels: ``forward`` takes one normalized (S, S, input_nc) fp32 image, returns the tanh
    output (output_nc, S', S') fp32, S' the network's output size (S for multiples of 4)."""

    def __init__(self, state: Mapping[str, np.ndarray], config: GeneratorConfig,
                 k: Kernels, where: str = "generator") -> None:  # fmt: skip
        refused = supports(config, k)
        if refused:
            raise TranslatorError(f"{where}: {refused}")
        self.config, self.k = config, k
        self._state, self._where = state, where
        self.keys: set[str] = set()  # every key the generator has (read, or BN's statistics)
        ngf, nb = config.ngf, RESNET_BLOCKS[config.arch]
        drop = 1 if config.use_dropout else 0
        # pix2pix's layout: model.1 the 7x7 conv, .4 and .7 the stride-2 ones (norms after
        # each), .10 on the blocks, then the two transposed convs and the last 7x7
        self.first = _conv(*self._conv("model.1", (ngf, config.input_nc, 7, 7)), k)
        self.down = [_conv(*self._conv(f"model.{i}", (2 * c, c, 3, 3)), k)
                     for i, c in ((4, ngf), (7, 2 * ngf))]  # fmt: skip
        self.norms = [self._norm(f"model.{i}", c) for i, c in ((2, ngf), (5, 2 * ngf), (8, 4 * ngf))]
        dim = 4 * ngf
        pres = [f"model.{i}.conv_block" for i in range(10, 10 + nb)]
        convs = [f"{pre}.{j}" for pre in pres for j in (1, 5 + drop)]
        weights = {c: self._conv(c, (dim, dim, 3, 3)) for c in convs}  # checked before any work
        # the filters (~0.2 s for a resnet_9blocks) on every core: ctypes lets go of the GIL
        with ThreadPoolExecutor(min(usable_cores(), len(convs))) as pool:
            made = dict(zip(convs, pool.map(lambda c: self._trunk_conv(*weights[c]), convs),
                            strict=True))  # fmt: skip
        blocks = [
            TrunkBlock(made[f"{pre}.1"], self._norm(f"{pre}.2", dim), made[f"{pre}.{5 + drop}"],
                       self._norm(f"{pre}.{6 + drop}", dim))
            for pre in pres
        ]  # fmt: skip
        self.trunk = Trunk(blocks, k, k.panel)
        up = 10 + nb
        self.up = [_conv_transpose(*self._conv(f"model.{i}", (c, c // 2, 3, 3), transposed=True), k)
                   for i, c in ((up, dim), (up + 3, dim // 2))]  # fmt: skip
        self.norms += [self._norm(f"model.{up + 1}", dim // 2), self._norm(f"model.{up + 4}", ngf)]
        last, bias = self._conv(f"model.{up + 7}", (config.output_nc, ngf, 7, 7), bias=True)
        self.last_k, self.out_nc = 7, config.output_nc
        self.last_w = np.ascontiguousarray(last.transpose(0, 2, 3, 1), np.float32)
        self.last_b = bias
        self._local = threading.local()
        del self._state

    # -- weights, each checked against the shape the config gives it
    def _get(self, key: str, shape: tuple[int, ...], dtype: type) -> np.ndarray:
        if key not in self._state:
            raise TranslatorError(f"{self._where}: no tensor {key!r} for {self.config.arch}")
        self.keys.add(key)
        a = np.asarray(self._state[key])
        if a.shape != shape or a.dtype.kind != "f":
            raise TranslatorError(
                f"{self._where}: {key} is {a.dtype} {list(a.shape)}, the header's "
                f"{self.config.arch} ngf {self.config.ngf} wants floats {list(shape)}"
            )
        return np.ascontiguousarray(a, dtype)

    def _conv(self, prefix: str, shape: tuple[int, ...], bias: bool | None = None,
              transposed: bool = False):  # fmt: skip
        """(weight fp32, bias fp32 or None): convs carry a bias before InstanceNorm only (and
        the last one always), as pix2pix builds them; a transposed conv's weight is (Cin, Cout,
        k, k)."""
        has_bias = self.config.norm == "instance" if bias is None else bias
        cout = shape[1] if transposed else shape[0]
        b = self._get(f"{prefix}.bias", (cout,), np.float32) if has_bias else None
        return self._get(f"{prefix}.weight", shape, np.float32), b

    def _norm(self, prefix: str, c: int) -> Norm:
        eps = 1e-5  # BatchNorm2d's and InstanceNorm2d's default, as generators.py builds them
        if self.config.norm == "instance":  # pix2pix's InstanceNorm2d: affine=False
            return Norm(None, None, eps)
        self.keys.update(f"{prefix}.{stat}" for stat in NORM_STATS)  # unused: train-mode BN
        return Norm(self._get(f"{prefix}.weight", (c,), np.float64),
                    self._get(f"{prefix}.bias", (c,), np.float64), eps)  # fmt: skip

    def _trunk_conv(self, weight: np.ndarray, bias: np.ndarray | None) -> TrunkConv:
        return TrunkConv(winograd_filters(weight, self.k, self.k.panel), bias)

    # -- the forward
    def forward(self, x: np.ndarray) -> np.ndarray:
        """(S, S, input_nc) fp32 -> (output_nc, S', S') fp32, on the calling thread."""
        k, ngf = self.k, self.config.ngf
        s_h, s_w = x.shape[:2]
        b = self._buffers(s_h, s_w)
        xp = np.pad(np.ascontiguousarray(x, np.float32), ((3, 3), (3, 3), (0, 0)), mode="reflect")
        # 7x7 conv into the interior of a zero-bordered map, for the first stride-2 conv
        a = b["a"]
        self._into(self.first, xp, 0, xp.shape[1] * xp.shape[2], 1, a, s_h, s_w)
        self._norm_relu(self.norms[0], a, 1, 1, s_h, s_w)
        h, w, src, c = s_h, s_w, a, ngf
        for i, dst in enumerate((b["d"], b["p"])):  # the stride-2 convs; the second into p
            oh, ow = (h - 1) // 2 + 1, (w - 1) // 2 + 1
            self._into(self.down[i], src, 0, src.shape[1] * c, 2, dst, oh, ow)
            self._norm_relu(self.norms[i + 1], dst, 1, 1, oh, ow)
            h, w, src, c = oh, ow, dst, 2 * c
        p = b["p"]
        self.trunk.run(p)
        # the transposed convs read input (t + 1, u + 1) past the map as zeros: p's bottom row
        # and right column (its reflected border) are zeroed and the interior read from (1, 1)
        p[h + 1, :, :] = 0.0
        p[:, w + 1, :] = 0.0
        e = b["e"]
        self._up(self.up[0], p, (p.shape[1] + 1) * c, p.shape[1] * c, e, e.shape[1], h, w)
        h, w, c = 2 * h, 2 * w, c // 2
        self._norm_relu(self.norms[3], e, 0, 0, h, w, e.shape[1])
        f = b["f"]
        self._up(self.up[1], e, 0, e.shape[1] * c, f, f.shape[1], h, w)
        h, w, c = 2 * h, 2 * w, c // 2
        self._norm_relu(self.norms[4], f, 0, 0, h, w, f.shape[1])
        y = np.empty((self.out_nc, h, w), np.float32)
        k.conv_few(x=f, h=h, w=w, c=c, weight=self.last_w, k=self.last_k, cout=self.out_nc,
                   p=self.last_k // 2, bias=self.last_b, y=y)  # fmt: skip
        return np.tanh(y, out=y)

    def _into(self, conv: _Direct, src: np.ndarray, at: int, sxh: int, step: int,
              dst: np.ndarray, oh: int, ow: int) -> None:  # fmt: skip
        """A conv whose (oh, ow) outputs go into the interior (from (1, 1)) of the zero-bordered
        dst; src's map starts at float ``at`` with row stride sxh."""
        row = dst.shape[1] * conv.cout
        conv.run(src, at, sxh, step, dst, [row + conv.cout], row, conv.cout, oh, ow)

    def _up(self, conv: _Direct, src: np.ndarray, at: int, sxh: int, dst: np.ndarray,
            dst_w: int, h: int, w: int) -> None:  # fmt: skip
        """A stride-2 transposed conv of the (h, w) map at float ``at`` of src (row stride sxh,
        zeros below and right of it) into dst's (2h, 2w) from (0, 0), rows of dst_w pixels."""
        row = dst_w * conv.cout
        bases = [(py * dst_w + px) * conv.cout for py in (0, 1) for px in (0, 1)]
        conv.run(src, at, sxh, 1, dst, bases, 2 * row, 2 * conv.cout, h, w)

    def _norm_relu(self, norm: Norm, x: np.ndarray, i0: int, j0: int, h: int, w: int,
                   wp: int | None = None) -> None:  # fmt: skip
        """The norm and the ReLU after it, in place on x's (h, w) pixels from (i0, j0)."""
        c = x.shape[2]
        row = (wp or x.shape[1]) * c
        where = {"x": x, "x_at": i0 * row + j0 * c, "h": h, "w": w, "sxh": row, "sxw": c, "c": c}
        stats = np.empty((3, c))
        self.k.norm_stats(**where, stats=stats)
        scale, shift = norm.affine(stats, h * w)
        self.k.norm_apply(**where, scale=scale, shift=shift, relu=True)

    def _buffers(self, s_h: int, s_w: int) -> dict[str, np.ndarray]:
        """This thread's maps for an (s_h, s_w) input, their borders zero (and kept so: only
        interiors are written, but p's, which the trunk reflects and ``forward`` zeroes)."""
        ngf = self.config.ngf
        h1, w1 = (s_h - 1) // 2 + 1, (s_w - 1) // 2 + 1
        h2, w2 = (h1 - 1) // 2 + 1, (w1 - 1) // 2 + 1
        return per_thread(self._local, (s_h, s_w), lambda: {
            "a": _zeros((s_h + 2, s_w + 2, ngf)),  # 7x7 out, zero border
            "d": _zeros((h1 + 2, w1 + 2, 2 * ngf)),  # stride-2 out, zero border
            "p": _zeros((h2 + 2, w2 + 2, 4 * ngf)),  # the trunk's map, padded
            "e": _zeros((2 * h2 + 1, 2 * w2 + 1, 2 * ngf)),  # up 1, zero below and right
            "f": _zeros((4 * h2, 4 * w2, ngf)),  # up 2
        })  # fmt: skip


# ---------------------------------------------------------------------------- images


def as_rgb(img: np.ndarray, index: int) -> np.ndarray:
    """uint8 (H, W, 3) from an RGB, RGBA or gray array, as PIL's convert("RGB")."""
    if not isinstance(img, np.ndarray) or img.dtype != np.uint8:
        raise TranslatorError(
            f"image {index}: expected a uint8 array, got {getattr(img, 'dtype', type(img))}"
        )
    if img.ndim == 2:
        return np.repeat(img[:, :, None], 3, axis=2)  # as PIL's convert("RGB") of an "L" image
    if img.ndim == 3 and img.shape[2] in (3, 4) and img.shape[0] > 0 and img.shape[1] > 0:
        return np.ascontiguousarray(img[:, :, :3])  # RGBA: alpha dropped, as PIL's convert("RGB")
    raise TranslatorError(f"image {index}: expected (H, W, 3) RGB, got shape {img.shape}")


def normalized(batch: np.ndarray) -> np.ndarray:
    """uint8 -> fp32 as torchvision's ToTensor + Normalize(0.5, 0.5): the same fp32 operations
    in the same order (/255, -0.5, /0.5), hence the same bits as the torch path."""
    x = batch.astype(np.float32)
    x /= np.float32(255)
    x -= np.float32(0.5)
    x /= np.float32(0.5)
    return x


def to_uint8(y: np.ndarray) -> np.ndarray:
    """PhotoSketch's ``(y + 1) / 2.0 * 255.0`` then ``astype(uint8)`` (truncation), in fp32."""
    y = y + np.float32(1)
    y /= np.float32(2)
    y *= np.float32(255)
    return y.astype(np.uint8)


def sketch(engine: ResnetEngine, rgb: np.ndarray, size: int, order: str) -> np.ndarray:
    """One RGB image -> its uint8 sketch at the image's size, PhotoSketch's pipeline: resize to
    size x size, normalize, the generator's channel 0, uint8, resize back (both translators)."""
    y = engine.forward(normalized(resize_bicubic(rgb, size, size, order)))[0]
    return resize_bicubic(to_uint8(y), rgb.shape[1], rgb.shape[0], order)


# ---------------------------------------------------------------------------- the translator


@dataclass(frozen=True)
class _Checkpoint:
    """What ``sketchify translate`` needs of a checkpoint: its config and digest."""

    path: str
    sha256: str
    generator: GeneratorConfig
    preprocess: PreprocessConfig
    training: dict[str, Any]

    def config(self) -> TranslatorConfig:
        return translator_config(self.generator, self.preprocess, self.training)


class NativeTranslator:
    """``Translator``'s ``fast`` CPU path for our ResNet checkpoints, without torch: the same
    outputs bit for bit (``ResnetEngine`` under both), one image per core on one thread each.
    ``load`` answers None where it does not apply (then ``Translator`` runs)."""

    precision = "fast"
    kernels = "engine"

    def __init__(self, checkpoint: _Checkpoint, engine: ResnetEngine, num_threads: int | None,
                 batch_size: int) -> None:  # fmt: skip
        self.checkpoint, self.engine = checkpoint, engine
        self.threads = num_threads or usable_cores()
        self.batch_size = batch_size
        self._pool: ThreadPoolExecutor | None = None

    @classmethod
    def load(cls, path: str | Path | None, precision: str = "auto", device: str = "cpu",
             batch_size: int = 8, num_threads: int | None = None,
             resize: str | None = None) -> NativeTranslator | None:  # fmt: skip
        from sketchify.hardware import resolve_translator_precision

        if batch_size < 1 or str(device) != "cpu":
            return None
        try:
            if resolve_translator_precision(precision, "cpu") != "fast":
                return None
        except ValueError:
            return None  # Translator words the error
        path = Path(path) if path is not None else DEFAULT_CHECKPOINT
        k = kernels(DEFAULT_TILE)
        if k is None or not path.is_file():
            return None
        read = _read_checkpoint(path)
        if read is None:
            return None
        ckpt, state = read
        if resize is not None:
            try:
                ckpt = replace(ckpt, preprocess=replace(ckpt.preprocess, resize=resize))
            except TranslatorError:
                return None  # Translator words the error
        if translatable(ckpt.generator, ckpt.preprocess.load_size):
            return None
        try:
            engine = ResnetEngine(state, ckpt.generator, k, str(path))
        except (TranslatorError, ValueError, KeyError, IndexError):
            return None  # a generator it does not run (supports), or weights off their header
        if set(state) - engine.keys:
            return None  # keys the generator does not have: Translator's load names them
        return cls(ckpt, engine, num_threads, batch_size)

    @property
    def sha256(self) -> str:
        return self.checkpoint.sha256

    @property
    def config(self) -> TranslatorConfig:
        cfg = self.checkpoint.config()
        cfg["inference"] = {"precision": self.precision, "device": "cpu"}
        return cfg

    @property
    def load_size(self) -> int:
        return self.checkpoint.preprocess.load_size

    def translate(self, images: Sequence[np.ndarray]) -> list[np.ndarray]:
        """uint8 (H, W, 3) RGB images (gray (H, W) and RGBA accepted) -> uint8 (H, W) sketches."""
        rgb = [as_rgb(img, i) for i, img in enumerate(images)]
        return self._map(self._one, rgb)

    def _one(self, rgb: np.ndarray) -> np.ndarray:
        return sketch(self.engine, rgb, self.load_size, pass_order(self.checkpoint.preprocess.resize))

    def _map(self, fn, items: Sequence[Any]) -> list[Any]:
        if self.threads == 1 or len(items) < 2:
            return [fn(x) for x in items]
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="translate")
        return list(self._pool.map(fn, items))


def _read_checkpoint(path: Path) -> tuple[_Checkpoint, dict[str, np.ndarray]] | None:
    """A ResNet checkpoint as numpy: ours (safetensors with our header), bare safetensors
    weights, or a PyTorch ``.pth`` state dict (PhotoSketch's, pix2pix's; ``pthfile.py``, no
    torch); None for anything else or anything wrong (``Translator`` loads it and says what)."""
    from safetensors import SafetensorError, safe_open

    from sketchify.translate.configs import is_safetensors, parse_header, read_metadata
    from sketchify.translate.digest import file_sha256
    from sketchify.translate.pthfile import PthError, read_state_dict

    meta = read_metadata(path)
    try:
        if meta is not None or is_safetensors(path):
            with safe_open(str(path), framework="numpy") as fh:
                tensors = {key: fh.get_tensor(key) for key in fh.keys()}  # noqa: SIM118
            state = {k: v for k, v in tensors.items() if "/" not in k}
        else:
            obj = read_state_dict(path)
            if isinstance(obj, Mapping) and isinstance(obj.get("state_dict"), Mapping):
                obj = obj["state_dict"]
            if not isinstance(obj, Mapping) or not obj:
                return None
            state = dict(obj)
        if not all(isinstance(v, np.ndarray) for v in state.values()):
            return None
        if meta and meta.get("kind"):
            if meta["kind"] != "translator":
                return None
            generator, preprocess, training = parse_header(meta)
        else:  # a state dict: its architecture from its keys and shapes, as checkpoints.py
            state, _source = _normalize_keys(state)
            generator = infer_generator_config(state, path)
            if generator.norm == "instance":
                state = {k: v for k, v in state.items() if not _is_norm_stat(k)}
            preprocess, training = PreprocessConfig(), {}
    except (KeyError, ValueError, TypeError, OSError, TranslatorError, SafetensorError, PthError):
        return None
    ckpt = _Checkpoint(str(path), file_sha256(path), generator, preprocess, training)
    return ckpt, state
