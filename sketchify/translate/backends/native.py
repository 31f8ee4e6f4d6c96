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
from functools import lru_cache
from pathlib import Path

import numpy as np

from sketchify.translate.backends.toomcook import R, matrices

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
    from sketchify.translate.precisions import cpu_features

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


class Kernels:
    """The compiled kernels for one tile size, with ctypes signatures."""

    def __init__(self, lib: ctypes.CDLL, m: int, width: int, path: Path) -> None:
        self.m, self.n, self.width, self.path = m, m + R - 1, width, path
        p, i, d = ctypes.c_void_p, ctypes.c_long, ctypes.c_int
        self.wino_in = lib.wino_in
        self.wino_in.argtypes = [p, i, i, i, i, i, i, i, p, p, d, p]
        self.wino_out = lib.wino_out
        self.wino_out.argtypes = [p, i, i, i, p, p, i, i, i, i, p]
        self.residual = lib.residual
        self.residual.argtypes = [p, i, i, p, i, i, i, i, i, p, p]
        self.reflect1 = lib.reflect1
        self.reflect1.argtypes = [p, i, i, i, i, i]
        self.norm_stats = lib.norm_stats
        self.norm_stats.argtypes = [p, i, i, i, i, i, p]
        self.norm_apply = lib.norm_apply
        self.norm_apply.argtypes = [p, i, i, i, i, i, p, p, d]
        self.tap_sum = lib.tap_sum
        self.tap_sum.argtypes = [p, i, i, i, i, i, p]
        self.gemm_points = lib.gemm_points
        self.gemm_points.argtypes = [p, i, i, p, i, p, i, i, i, i, i, i]
        self.conv_taps = lib.conv_taps
        self.conv_taps.argtypes = [p, i, i, i, p, p, p, p, i, p, p, p, i, i, i, i]
        self.conv_few = lib.conv_few
        self.conv_few.argtypes = [p, i, i, i, p, i, i, i, p, p]
        self.winograd_filters = lib.winograd_filters
        self.winograd_filters.argtypes = [p, i, i, i, p, p]
        for fn in (self.wino_in, self.wino_out, self.residual, self.reflect1, self.norm_stats,
                   self.norm_apply, self.tap_sum, self.gemm_points, self.conv_taps,
                   self.conv_few):  # fmt: skip
            fn.restype = None
        self.winograd_filters.restype = ctypes.c_int
        # the GEMMs' panel width (None: torch's bmm runs them): ours were 1.0-1.05x MKL's via
        # bmm at 256 channels with AVX-512 and 1.16-1.21x restricted to AVX2, 1.3-1.5x at 64
        # (benchmarks/gemm_bench.py)
        self.panel = None if "bmm" in _switches() else 2 * width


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
        reason = " ".join(str(err).split()) or type(err).__name__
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
        "\0".join([*texts, compiler_id, " ".join(flags), _cpu_flags()]).encode()
    ).hexdigest()[:24]
    return cc, flags, src, width, cache_dir() / f"winograd_f{m}_{key}.so"


def _lock(f) -> None:
    try:
        import fcntl
    except ImportError:  # not POSIX: concurrent builders each rename a whole file anyway
        return
    fcntl.flock(f, fcntl.LOCK_EX)


def _cpu_flags() -> str:
    """The CPU's flags line (``-march=native`` builds for it): part of the cache key."""
    try:
        for line in Path("/proc/cpuinfo").read_text(errors="replace").splitlines():
            if line.startswith(("flags", "Features")):
                return line
    except OSError:
        pass
    import platform

    return platform.processor()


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
