"""Native kernels for the ``fast`` path: the residual trunk's Winograd transforms fused with its
norms, padding and residual adds, and its GEMMs; per-sample norms; a tap conv's shifted adds.

In plain torch each step of a residual block is its own pass over a 4 MB map (reflection pad,
gather of overlapping tiles, two 1-D transform passes, the GEMMs, two more passes and a scatter,
the norm's statistics, its affine, the residual add): on one core the passes cost as much as the
GEMMs. These kernels do, per 10x10 tile and per block of channels, in L1: the gather (with the
previous norm's affine and ReLU applied on the way in, zeros past the edge) and both passes of
B^T d B; and, from the GEMMs' products, both passes of A^T p A, the bias, the store into a
(padded) map and the norm's statistics. The GEMMs between them are register-tiled over packed
filters, the next point's prefetched (``gemm_points``: 1.0-1.1x MKL's with AVX-512, 1.2x with
AVX2, measured by ``benchmarks/gemm_bench.py``).

The C source is ``csrc/kernels.c`` and ``csrc/vectors.h`` (package data) plus two headers
generated here from the same fp32 transform matrices the torch path uses (``params.h``,
``transforms.h``), so each coefficient is a literal and the compiler drops the zeros and ones. It
is compiled once per machine with the system's C compiler (``$CC``, else ``cc``) at ``-O3
-march=native -Wall -Werror`` into the user's cache (``$XDG_CACHE_HOME/sketchify/native``, else
``~/.cache/...``), keyed by the source, the compiler binary and the CPU's flags, and loaded with
ctypes (which releases the GIL for each call, so images on separate cores run their kernels in
parallel). With ``SKETCHIFY_NATIVE=0`` ``kernels()`` is None and the torch path runs (the same
arithmetic within rounding); where they cannot be built, it is None too, and one log line says
why and that the torch path runs instead.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeAlias

import numpy as np

from sketchify.hardware import cpu_flags_line
from sketchify.io import one_line
from sketchify.translate.backends.toomcook import R, matrices

if TYPE_CHECKING:  # the trunk passes torch tensors; the engine never imports torch
    import torch

log = logging.getLogger("sketchify")

ENV_SWITCH = "SKETCHIFY_NATIVE"
CB = 32
"""Channels per block: a tile's 10x10 block is 12.8 KB, two of them stay in L1."""


def _lit(v: float) -> str:
    """An fp32 literal exact to the bit (the torch path rounds the matrices to fp32 too)."""
    return f"{float(np.float32(v))!r}f"


def _sum(coefs: dict[str, float]) -> str:
    """``sum k * name`` as C, with literals (zeros dropped, ones as adds)."""
    terms = []
    for name, k in coefs.items():
        k = float(np.float32(k))
        if k == 0.0:
            continue
        sign = "+ " if k > 0 else "- "
        terms.append(sign + (name if abs(k) == 1.0 else f"{_lit(abs(k))} * {name}"))
    if not terms:
        return "(v8){0}"
    expr = " ".join(terms)
    return expr[2:] if expr.startswith("+ ") else "-" + expr[2:]


def _pairs(vectors: np.ndarray) -> list[tuple[int, int]]:
    """Pairs (u, v) of rows with v = u up to the signs of some entries (the points +p and -p of
    Winograd's matrices): each entry of v is +-that of u."""
    out, used = [], set()
    for u in range(len(vectors)):
        for v in range(u + 1, len(vectors)):
            if u in used or v in used:
                continue
            a, b = vectors[u], vectors[v]
            same, opposite = np.isclose(a, b, atol=0), np.isclose(a, -b, atol=0)
            if np.any(a != 0) and np.all(same | opposite) and np.any(opposite & (a != 0)):
                out.append((u, v))
                used |= {u, v}
    return out


def _transform(name: str, mat: np.ndarray, affine_relu: bool = False) -> str:
    """``name(s, ss, d, ds)``: d[o*ds] = sum_i mat[o, i] s[i*ss], one vector of channels at a
    time, every coefficient a literal. Rows of ``mat`` that are +-each other (its points +p and
    -p) share their work: d[u] = E + O and d[v] = E - O, E and O each half the terms; columns
    that are, likewise, through their sum and difference. ``affine_relu``: the inputs are
    relu(s * a + b) (vectors ``a``, ``b``: the previous norm, applied as read)."""
    mat = mat.astype(np.float32).astype(np.float64)
    rows, cols = mat.shape
    if affine_relu:
        lines = [f"    const v8 x{i} = RELU(LD(s + {i} * ss) * a + b);" for i in range(cols)]
    else:
        lines = [f"    const v8 x{i} = LD(s + {i} * ss);" for i in range(cols)]
    # columns in +- pairs: x_u and x_v enter every row as k (x_u +- x_v)
    names: list[dict[str, float]] = [{f"x{i}": mat[o, i] for i in range(cols)} for o in range(rows)]
    for u, v in _pairs(mat.T):
        lines.append(f"    const v8 s{u} = x{u} + x{v}, t{u} = x{u} - x{v};")
        for o in range(rows):
            k_u, k_v = names[o].pop(f"x{u}"), names[o].pop(f"x{v}")
            names[o][("s" if k_u == k_v else "t") + str(u)] = k_u
    done: set[int] = set()
    for u, v in _pairs(mat):  # rows in +- pairs: E from the entries they share, O the others
        even = {n: k for n, k in names[u].items() if k == names[v][n]}
        odd = {n: k for n, k in names[u].items() if k != names[v][n]}
        lines.append(f"    const v8 e{u} = {_sum(even)}, o{u} = {_sum(odd)};")
        lines.append(f"    ST(d + {u} * ds, e{u} + o{u});")
        lines.append(f"    ST(d + {v} * ds, e{u} - o{u});")
        done |= {u, v}
    for o in range(rows):
        if o not in done:
            lines.append(f"    ST(d + {o} * ds, {_sum(names[o])});")
    extra = ", v8 a, v8 b" if affine_relu else ""
    return (
        f"static inline void {name}(const float *restrict s, long ss, float *restrict d, long ds"
        f"{extra}) {{\n" + "\n".join(lines) + "\n}\n"
    )



def vector_width() -> int:
    """fp32 lanes per vector: 16 (one zmm) with AVX-512 -- 20-30% faster kernels there than
    eight, measured -- else 8 (one ymm, or two xmm)."""
    from sketchify.hardware import cpu_features

    return 16 if cpu_features().avx512f else 8


CSRC = Path(__file__).with_name("csrc")
"""Where ``kernels.c`` and ``vectors.h`` live (package data, installed beside this module)."""
SHIPPED = ("kernels.c", "vectors.h")
# -Wall -Werror: a warning in the kernels is a build failure (then the torch path runs and says
# so), never a library that does something unintended
CFLAGS = ("-O3", "-fPIC", "-shared", "-std=gnu99", "-ffp-contract=fast", "-Wall", "-Werror")


def source(m: int, width: int = 8) -> dict[str, str]:
    """The C source of the kernels for F(m x m, 3 x 3), ``width`` channels per vector: file name
    -> text. ``params.h`` (tile, channel block, vector width) and ``transforms.h`` (the Winograd
    transforms, every coefficient a literal) are generated here; the rest is ``csrc/``."""
    at, _, bt = matrices(m)
    n = m + R - 1
    if CB % width:
        raise ValueError(f"vector width {width} must divide the channel block {CB}")
    files = {
        "params.h": f"#define M {m}\n#define N {n}\n#define CB {CB}\n#define VW {width}\n",
        "transforms.h": _transform("tr_b", bt)
        + _transform("tr_b_relu", bt, affine_relu=True)
        + _transform("tr_a", at),
    }
    for name in SHIPPED:
        try:
            files[name] = (CSRC / name).read_text()
        except OSError as err:
            raise BuildError(f"{CSRC / name}: {err.strerror or err} (an incomplete install)") from err
    return files


class BuildError(Exception):
    """The native kernels cannot be had: no compiler, a failed build, an unreadable source."""


class KernelArgumentError(ValueError):
    """A native kernel was called with buffers or sizes that do not fit: raised before the call,
    so a wrong stride or shape is an error here instead of memory written out of bounds."""


Buffer: TypeAlias = "np.ndarray | torch.Tensor"
"""What a kernel reads or writes: a numpy array or a dense CPU torch tensor."""


def _address(fn: str, name: str, buf: Buffer, dtype: str, at: int, extent: int) -> int:
    """The address of element ``at`` of ``buf``, after checking that the kernel's ``extent``
    elements from there lie inside it and that it holds ``dtype`` in one dense block."""
    if at < 0 or extent < 0:
        raise KernelArgumentError(f"{fn}: {name} offset {at} / extent {extent} is negative")
    if isinstance(buf, np.ndarray):
        if buf.dtype != np.dtype(dtype):
            raise KernelArgumentError(f"{fn}: {name} is {buf.dtype}, not {dtype}")
        if not buf.flags.c_contiguous:
            raise KernelArgumentError(f"{fn}: {name} is not C-contiguous (strides {buf.strides})")
        size, base = buf.size, buf.ctypes.data
        item = buf.itemsize
    elif hasattr(buf, "data_ptr"):  # a torch tensor (torch is imported where one exists)
        import torch

        if str(buf.dtype) != f"torch.{dtype}":
            raise KernelArgumentError(f"{fn}: {name} is {buf.dtype}, not {dtype}")
        if buf.device.type != "cpu":
            raise KernelArgumentError(f"{fn}: {name} is on {buf.device}, not the CPU")
        dense = buf.is_contiguous() or (
            buf.dim() == 4 and buf.is_contiguous(memory_format=torch.channels_last)
        )
        if not dense:
            raise KernelArgumentError(f"{fn}: {name} is not dense (strides {buf.stride()})")
        size, base, item = buf.numel(), buf.data_ptr(), buf.element_size()
    else:
        raise KernelArgumentError(f"{fn}: {name} is a {type(buf).__name__}, not an array")
    if at + extent > size:
        raise KernelArgumentError(
            f"{fn}: {name} holds {size} elements; the call reaches element {at + extent} "
            "(a stride, shape or offset too large)"
        )
    return base + at * item


def _extent(rows: int, row_stride: int, cols: int, col_stride: int, inner: int) -> int:
    """Elements spanned by rows x cols pixels of ``inner`` contiguous elements (0 if empty)."""
    if rows <= 0 or cols <= 0:
        return 0
    return (rows - 1) * row_stride + (cols - 1) * col_stride + inner


def _sizes(fn: str, **sizes: int) -> None:
    for name, v in sizes.items():
        if not isinstance(v, int | np.integer) or v < 0:
            raise KernelArgumentError(f"{fn}: {name} must be a non-negative integer, not {v!r}")


class Kernels:
    """The compiled kernels for one tile size. Each is called through a keyword-only method
    that checks every buffer (dtype, density, and that what the kernel touches lies inside it,
    from the same strides and sizes the kernel gets) and raises ``KernelArgumentError`` before
    the call; sizes are in elements, ``*_at`` an element offset into a buffer."""

    def __init__(self, lib: ctypes.CDLL, m: int, width: int, path: Path) -> None:
        self.m, self.n, self.width, self.path = m, m + R - 1, width, path
        p, i, d = ctypes.c_void_p, ctypes.c_long, ctypes.c_int
        sig = {
            "wino_in": [p, i, i, i, i, i, i, i, p, p, d, p],
            "wino_out": [p, i, i, i, p, p, i, i, i, i, p],
            "residual": [p, i, i, p, i, i, i, i, i, p, p],
            "reflect1": [p, i, i, i, i, i],
            "norm_stats": [p, i, i, i, i, i, p],
            "norm_apply": [p, i, i, i, i, i, p, p, d],
            "tap_sum": [p, i, i, i, i, i, p],
            "gemm_points": [p, i, i, p, i, p, i, i, i, i, i, i],
            "conv_taps": [p, i, i, i, p, p, p, p, i, p, p, p, i, i, i, i],
            "conv_few": [p, i, i, i, p, i, i, i, p, p],
            "winograd_filters": [p, i, i, i, p, p],
        }
        self._c: dict[str, Any] = {}
        for name, argtypes in sig.items():
            fn = getattr(lib, name)
            fn.argtypes = argtypes
            fn.restype = ctypes.c_int if name == "winograd_filters" else None
            self._c[name] = fn
        # the GEMMs' panel width (None: torch's bmm runs them): ours were 1.0-1.05x MKL's via
        # bmm at 256 channels with AVX-512 and 1.16-1.21x restricted to AVX2, 1.3-1.5x at 64
        # (benchmarks/gemm_bench.py)
        self.panel = None if "bmm" in _switches() else 2 * width

    def _channels(self, fn: str, c: int) -> None:
        if c % self.width:
            raise KernelArgumentError(f"{fn}: {c} channels are not vectors of {self.width}")

    def _affine(self, fn: str, scale: Buffer | None, shift: Buffer | None, c: int,
                required: bool) -> tuple[int | None, int | None]:  # fmt: skip
        if (scale is None) != (shift is None) or (required and scale is None):
            raise KernelArgumentError(f"{fn}: scale and shift go together")
        if scale is None:
            return None, None
        return (_address(fn, "scale", scale, "float32", 0, c),
                _address(fn, "shift", shift, "float32", 0, c))  # fmt: skip

    def wino_in(self, *, x: Buffer, h: int, w: int, sxh: int, sxw: int, c: int, th: int,
                tw: int, v: Buffer, x_at: int = 0, scale: Buffer | None = None,
                shift: Buffer | None = None, relu: bool = False) -> None:  # fmt: skip
        """Winograd input transform of an (h, w) map of c channels (pixel strides sxh, sxw)
        into v, (th*tw, n*n, c); scale/shift: the previous norm, applied (then ReLU) as read."""
        fn = "wino_in"
        _sizes(fn, h=h, w=w, sxh=sxh, sxw=sxw, c=c, th=th, tw=tw)
        self._channels(fn, c)
        px = _address(fn, "x", x, "float32", x_at, _extent(h, sxh, w, sxw, c))
        pv = _address(fn, "v", v, "float32", 0, th * tw * self.n * self.n * c)
        a, b = self._affine(fn, scale, shift, c, required=False)
        self._c[fn](px, h, w, sxh, sxw, c, th, tw, a, b, int(relu), pv)

    def wino_out(self, *, p: Buffer, th: int, tw: int, c: int, y: Buffer, oh: int, ow: int,
                 syh: int, syw: int, y_at: int = 0, bias: Buffer | None = None,
                 stats: Buffer | None = None) -> None:  # fmt: skip
        """Output transform of the products p, (th*tw, n*n, c), into y's (oh, ow) pixels (plus
        bias); stats: (3, c) float64 shifted sums of the outputs, added to."""
        fn = "wino_out"
        _sizes(fn, th=th, tw=tw, c=c, oh=oh, ow=ow, syh=syh, syw=syw)
        self._channels(fn, c)
        if th * self.m < oh or tw * self.m < ow:
            raise KernelArgumentError(f"{fn}: {th}x{tw} tiles of {self.m} do not cover {oh}x{ow}")
        pp = _address(fn, "p", p, "float32", 0, th * tw * self.n * self.n * c)
        py = _address(fn, "y", y, "float32", y_at, _extent(oh, syh, ow, syw, c))
        pb = None if bias is None else _address(fn, "bias", bias, "float32", 0, c)
        ps = None if stats is None else _address(fn, "stats", stats, "float64", 0, 3 * c)
        self._c[fn](pp, th, tw, c, pb, py, oh, ow, syh, syw, ps)

    def residual(self, *, x: Buffer, sxh: int, sxw: int, z: Buffer, szh: int, szw: int, h: int,
                 w: int, c: int, scale: Buffer, shift: Buffer, x_at: int = 0) -> None:  # fmt: skip
        """x += z * scale + shift over (h, w) pixels of c channels, in place."""
        fn = "residual"
        _sizes(fn, sxh=sxh, sxw=sxw, szh=szh, szw=szw, h=h, w=w, c=c)
        self._channels(fn, c)
        px = _address(fn, "x", x, "float32", x_at, _extent(h, sxh, w, sxw, c))
        pz = _address(fn, "z", z, "float32", 0, _extent(h, szh, w, szw, c))
        a, b = self._affine(fn, scale, shift, c, required=True)
        self._c[fn](px, sxh, sxw, pz, szh, szw, h, w, c, a, b)

    def reflect1(self, *, p: Buffer, hp: int, wp: int, sph: int, spw: int, c: int) -> None:
        """Reflection padding by one pixel, in place, of an (hp, wp) buffer whose interior is set."""
        fn = "reflect1"
        _sizes(fn, hp=hp, wp=wp, sph=sph, spw=spw, c=c)
        if hp < 3 or wp < 3:
            raise KernelArgumentError(f"{fn}: a {hp}x{wp} padded map has no interior to reflect")
        pp = _address(fn, "p", p, "float32", 0, _extent(hp, sph, wp, spw, c))
        self._c[fn](pp, hp, wp, sph, spw, c)

    def norm_stats(self, *, x: Buffer, h: int, w: int, sxh: int, sxw: int, c: int,
                   stats: Buffer, x_at: int = 0) -> None:  # fmt: skip
        """A per-sample norm's shifted sums over (h, w) pixels into stats, (3, c) float64."""
        fn = "norm_stats"
        _sizes(fn, h=h, w=w, sxh=sxh, sxw=sxw, c=c)
        self._channels(fn, c)
        if h < 1 or w < 1:
            raise KernelArgumentError(f"{fn}: an empty {h}x{w} map has no statistics")
        px = _address(fn, "x", x, "float32", x_at, _extent(h, sxh, w, sxw, c))
        ps = _address(fn, "stats", stats, "float64", 0, 3 * c)
        self._c[fn](px, h, w, sxh, sxw, c, ps)

    def norm_apply(self, *, x: Buffer, h: int, w: int, sxh: int, sxw: int, c: int,
                   scale: Buffer, shift: Buffer, relu: bool, x_at: int = 0) -> None:  # fmt: skip
        """x = x * scale + shift (then ReLU), in place over (h, w) pixels of c channels."""
        fn = "norm_apply"
        _sizes(fn, h=h, w=w, sxh=sxh, sxw=sxw, c=c)
        self._channels(fn, c)
        px = _address(fn, "x", x, "float32", x_at, _extent(h, sxh, w, sxw, c))
        a, b = self._affine(fn, scale, shift, c, required=True)
        self._c[fn](px, h, w, sxh, sxw, c, a, b, int(relu))

    def tap_sum(self, *, z: Buffer, k: int, cout: int, h: int, w: int, p: int, y: Buffer) -> None:
        """A tap conv's shifted sums: z (k*k*cout, h, w) -> y (cout, oh, ow), padding p folded."""
        fn = "tap_sum"
        _sizes(fn, k=k, cout=cout, h=h, w=w, p=p)
        if p >= h or p >= w or k < 1:
            raise KernelArgumentError(f"{fn}: padding {p} needs a map larger than {h}x{w}")
        oh, ow = h + 2 * p - k + 1, w + 2 * p - k + 1
        if oh < 1 or ow < 1:
            raise KernelArgumentError(f"{fn}: a {k}x{k} conv of a {h}x{w} map has no outputs")
        pz = _address(fn, "z", z, "float32", 0, k * k * cout * h * w)
        py = _address(fn, "y", y, "float32", 0, cout * oh * ow)
        self._c[fn](pz, k, cout, h, w, p, py)

    def gemm_points(self, *, a: Buffer, sa: int, lda: int, b: Buffer, sb: int, c: Buffer,
                    sc: int, ldc: int, points: int, rows: int, cols: int,
                    depth: int) -> None:  # fmt: skip
        """For each of ``points`` points: c = a @ b, a (rows, depth) at row stride lda, b packed
        in panels of 2 * width columns, c (rows, cols) at row stride ldc; point q's matrices
        q*sa, q*sb, q*sc elements in."""
        fn = "gemm_points"
        _sizes(fn, sa=sa, lda=lda, sb=sb, sc=sc, ldc=ldc, points=points, rows=rows, cols=cols,
               depth=depth)  # fmt: skip
        nr = 2 * self.width
        if cols % nr:
            raise KernelArgumentError(f"{fn}: {cols} columns are not panels of {nr}")
        if points < 1:
            return
        last = points - 1
        pa = _address(fn, "a", a, "float32", 0, last * sa + _extent(rows, lda, 1, 0, depth))
        pb = _address(fn, "b", b, "float32", 0, last * sb + cols * depth)
        pc = _address(fn, "c", c, "float32", 0, last * sc + _extent(rows, ldc, 1, 0, cols))
        self._c[fn](pa, sa, lda, pb, sb, pc, sc, ldc, points, rows, cols, depth)

    def conv_taps(self, *, x: Buffer, sxh: int, sxw: int, ntaps: np.ndarray, off: np.ndarray,
                  cins: np.ndarray, weights: Sequence[np.ndarray], cout: int,
                  bias: Buffer | None, y: Buffer, ybase: np.ndarray, syh: int, syw: int,
                  oh: int, ow: int, x_at: int = 0) -> None:  # fmt: skip
        """Direct convs, one per phase p: ntaps[p] taps (element offsets ``off``, one phase's
        after another's) of cins[p] elements, packed weights[p], into y from ybase[p]."""
        fn = "conv_taps"
        _sizes(fn, sxh=sxh, sxw=sxw, cout=cout, syh=syh, syw=syw, oh=oh, ow=ow)
        self._channels(fn, cout)
        nph = len(weights)
        for name, arr in (("ntaps", ntaps), ("cins", cins), ("ybase", ybase)):
            if len(arr) != nph:
                raise KernelArgumentError(f"{fn}: {len(arr)} {name} for {nph} phases")
        if len(off) != int(np.sum(ntaps)):
            raise KernelArgumentError(f"{fn}: {len(off)} tap offsets for {int(np.sum(ntaps))} taps")
        if nph == 0 or oh == 0 or ow == 0:
            return
        if int(np.min(off)) < 0 or int(np.min(ybase)) < 0:
            raise KernelArgumentError(f"{fn}: a negative tap offset or output base")
        for q, wq in enumerate(weights):
            _address(fn, f"weights[{q}]", wq, "float32", 0, int(ntaps[q]) * int(cins[q]) * cout)
        reach = int(np.max(off)) + int(np.max(cins))
        px = _address(fn, "x", x, "float32", x_at, _extent(oh, sxh, ow, sxw, 0) + reach)
        py = _address(fn, "y", y, "float32", 0, int(np.max(ybase)) + _extent(oh, syh, ow, syw, cout))
        pbias = None if bias is None else _address(fn, "bias", bias, "float32", 0, cout)
        longs = [np.ascontiguousarray(a, np.int64) for a in (ntaps, off, cins, ybase)]
        ptrs = np.array([wq.ctypes.data for wq in weights], np.uint64)
        self._c[fn](px, sxh, sxw, nph, longs[0].ctypes.data, longs[1].ctypes.data,
                    longs[2].ctypes.data, ptrs.ctypes.data, cout, pbias, py,
                    longs[3].ctypes.data, syh, syw, oh, ow)  # fmt: skip

    def conv_few(self, *, x: Buffer, h: int, w: int, c: int, weight: Buffer, k: int, cout: int,
                 p: int, bias: Buffer | None, y: Buffer) -> None:  # fmt: skip
        """A k x k conv with few outputs on an (h, w, c) map, reflection padding p folded in:
        y (cout, oh, ow); weight (cout, k*k, c)."""
        fn = "conv_few"
        _sizes(fn, h=h, w=w, c=c, k=k, cout=cout, p=p)
        self._channels(fn, c)
        if p >= h or p >= w or not 1 <= k <= 7:
            raise KernelArgumentError(f"{fn}: a {k}x{k} conv padded by {p} of a {h}x{w} map")
        oh, ow = h + 2 * p - k + 1, w + 2 * p - k + 1
        if oh < 1 or ow < 1:
            raise KernelArgumentError(f"{fn}: a {k}x{k} conv of a {h}x{w} map has no outputs")
        pxx = _address(fn, "x", x, "float32", 0, h * w * c)
        pw = _address(fn, "weight", weight, "float32", 0, cout * k * k * c)
        pb = None if bias is None else _address(fn, "bias", bias, "float32", 0, cout)
        py = _address(fn, "y", y, "float32", 0, cout * oh * ow)
        self._c[fn](pxx, h, w, c, pw, k, cout, p, pb, py)

    def winograd_filters(self, *, w: Buffer, cin: int, cout: int, panel: int, g: Buffer,
                         u: Buffer) -> bool:  # fmt: skip
        """Winograd filters of the 3x3 filters w (cin, 3, 3, cout) with g (n, 3) float64 into
        u, (n*n, cin*cout) in panels of ``panel`` columns; False where no scratch was had."""
        fn = "winograd_filters"
        _sizes(fn, cin=cin, cout=cout, panel=panel)
        if panel < 1 or cout % panel:
            raise KernelArgumentError(f"{fn}: {cout} output channels are not panels of {panel}")
        pw = _address(fn, "w", w, "float32", 0, cin * 9 * cout)
        pg = _address(fn, "g", g, "float64", 0, self.n * 3)
        pu = _address(fn, "u", u, "float32", 0, self.n * self.n * cin * cout)
        return self._c[fn](pw, cin, cout, panel, pg, pu) == 0


def enabled() -> bool:
    return not _switches() & {"0", "false", "no", "off"}


def _switches() -> set[str]:
    """``SKETCHIFY_NATIVE``, comma-separated: unset or 1 (build for this CPU), 0 (the torch
    path), ``avx2`` (an AVX2 + FMA build with 8-lane vectors, what AVX2-only CPUs run: for
    measuring them on an AVX-512 one, beside ``ATEN_CPU_CAPABILITY=avx2`` and
    ``MKL_ENABLE_INSTRUCTIONS=AVX2``), ``bmm`` (the native kernels with torch's bmm for the
    GEMMs: for measuring ours); e.g. ``avx2,bmm``."""
    return {w.strip() for w in os.environ.get(ENV_SWITCH, "1").lower().split(",")}


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "sketchify" / "native"


_WHY: dict[int, str] = {}


@lru_cache(maxsize=4)
def kernels(m: int) -> Kernels | None:
    """The kernels for F(m x m, 3 x 3), compiled on first use; None where they cannot be.

    None only when switched off (``SKETCHIFY_NATIVE=0``) or when they cannot be built or loaded:
    then, once per process, one log line names the reason and says that the torch path runs
    (``unavailable`` gives the reason), so a slower path is never taken silently."""
    _WHY.pop(m, None)
    if not enabled():
        return None
    try:
        return _load(m)
    except BuildError as err:
        reason = str(err)
    except (OSError, subprocess.SubprocessError, ValueError) as err:  # a read-only cache, ...
        reason = one_line(err)
    _WHY[m] = reason
    log.warning("native kernels unavailable: %s; the torch fast path runs instead", reason)
    return None


def unavailable(m: int) -> str | None:
    """Why ``kernels(m)`` is None (after it was called): the build's one-line reason,
    ``switched off`` for ``SKETCHIFY_NATIVE=0``, or None when the kernels are there."""
    if not enabled():
        return f"switched off ({ENV_SWITCH}={os.environ.get(ENV_SWITCH)})"
    kernels(m)
    return _WHY.get(m)


def compiler() -> str | None:
    """The C compiler the kernels are built with: ``$CC`` (else ``cc``), else ``gcc``."""
    return shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")


def _load(m: int, width: int | None = None) -> Kernels:
    cc, flags, src, width, out = _plan(m, width)
    for attempt in range(2):
        if not out.is_file():
            out.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
            with open(out.parent / ".lock", "w") as lock:
                _lock(lock)  # relabel's workers start together: one compiles, the others wait
                if not out.is_file():
                    _build(cc, flags, src, out)
        try:
            return Kernels(ctypes.CDLL(str(out)), m, width, out)
        except OSError:
            if attempt:
                raise
            out.unlink(missing_ok=True)  # a damaged build in the cache: make it again
    raise AssertionError("unreachable")  # the second attempt returns or raises


def _plan(m: int, width: int | None = None):
    """(compiler, flags, source files, vector width, cached library path)."""
    cc = compiler()
    if cc is None:
        raise BuildError(f"no C compiler (${{CC}} or cc; CC={os.environ.get('CC', 'unset')})")
    avx2 = "avx2" in _switches()
    arch = "-march=haswell" if avx2 else "-march=native"
    width = width or (8 if avx2 else vector_width())
    src = source(m, width)
    flags = [*CFLAGS[:1], arch, *CFLAGS[1:]]
    # the compiler binary's identity stands for its version: no subprocess at every start-up
    real = os.path.realpath(cc)
    st = os.stat(real)
    compiler_id = f"{real}:{st.st_size}:{st.st_mtime_ns}"
    texts = [f"{name}\0{text}" for name, text in sorted(src.items())]
    key = hashlib.sha256(
        "\0".join([*texts, compiler_id, " ".join(flags), cpu_flags_line()]).encode()
    ).hexdigest()[:24]
    return cc, flags, src, width, cache_dir() / f"winograd_f{m}_{key}.so"


def _lock(f) -> None:
    try:
        import fcntl
    except ImportError:  # not POSIX: concurrent builders each rename a whole file anyway
        return
    fcntl.flock(f, fcntl.LOCK_EX)


def _build(cc: str, flags: list[str], src: dict[str, str], out: Path) -> None:
    """Compile ``src`` to ``out`` atomically (concurrent builders each rename a whole file);
    a failure raises ``BuildError`` with the compiler's first error line."""
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        for name, text in src.items():
            (Path(tmp) / name).write_text(text)
        so = Path(tmp) / out.name
        try:
            done = subprocess.run(
                [cc, *flags, "-o", str(so), str(Path(tmp) / "kernels.c")],
                capture_output=True,
                timeout=300,
                text=True,
            )
        except subprocess.TimeoutExpired as err:
            raise BuildError(f"{cc} took over {err.timeout:.0f} s") from err
        if done.returncode != 0:
            raise BuildError(f"{cc} failed (exit {done.returncode}): {_first_error(done.stderr, tmp)}")
        os.replace(so, out)


def _first_error(stderr: str, tmp: str) -> str:
    """The compiler's first error line (else its first line), without the temporary folder."""
    lines = [line.strip() for line in stderr.replace(tmp + os.sep, "").splitlines() if line.strip()]
    return next((x for x in lines if "error" in x), lines[0] if lines else "no message")
