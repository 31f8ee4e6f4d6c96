"""The machine, in one place: the CPU's real flags, its model name, and the one ``auto``
precision decision every stage makes from them (the translator, relabel, finetune-gan, distill
and the policy trainer), plus the flags line the native kernels' build is keyed by.

Translator precisions (``translate``, ``relabel``, ``preview``): fp32: exact, conv for conv as
PhotoSketch; fast: fp32 with Winograd 3x3 convs; bf16: bf16 weights and activations with fp32 norm
statistics. Training precisions (``finetune-gan``, ``train-policy``): fp32, or bf16 autocast.

``auto`` is decided once, here, by ``auto_compute``: bf16 where the hardware runs it natively --
CUDA devices that support it, CPUs with AMX (``amx_bf16``) or AVX512-BF16 (``avx512_bf16``) -- and
fp32 everywhere else (AVX-512 without BF16, AVX2, older): there oneDNN emulates bf16 and runs it
~5x slower than fp32. The translator then spells fp32 as ``fast`` (same arithmetic type, faster
algorithm), so all four stages agree on the compute type on one machine. The CPU's flags come from
``/proc/cpuinfo`` (what the kernel enabled), with torch's probes as the fallback off Linux.

Torch is imported only when a CUDA device is asked about, so configs and CLIs stay cheap.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

PRECISIONS = ("auto", "fast", "fp32", "bf16")
"""The translator's precisions."""

TRAIN_PRECISIONS = ("auto", "bf16", "fp32")
"""The training stages' precisions (autocast or not)."""

COMPUTE_TYPES = {"fast": "fp32", "fp32": "fp32", "bf16": "bf16"}
"""A resolved precision -> the arithmetic type it computes in."""

CPUINFO = Path("/proc/cpuinfo")


@dataclass(frozen=True)
class CpuFeatures:
    """The CPU capabilities that decide ``auto`` (flag names as Linux spells them)."""

    amx_bf16: bool = False
    avx512_bf16: bool = False
    avx512f: bool = False
    avx2: bool = False

    @property
    def fast_bf16(self) -> bool:
        """Where oneDNN runs bf16 convs and GEMMs natively; elsewhere bf16 is emulated."""
        return self.amx_bf16 or self.avx512_bf16

    @property
    def isa(self) -> str:
        """The best of the four, as a word for logs and benchmark headers."""
        for name in ("amx_bf16", "avx512_bf16", "avx512f", "avx2"):
            if getattr(self, name):
                return name
        return "baseline"


def parse_cpuinfo(text: str) -> CpuFeatures:
    """The flags every core reports (a feature only some cores have is not relied on)."""
    sets = [set(line.split(":", 1)[1].split()) for line in text.splitlines()
            if line.startswith(("flags", "Features")) and ":" in line]  # fmt: skip
    common = set.intersection(*sets) if sets else set()
    return CpuFeatures(**{name: name in common for name in ("amx_bf16", "avx512_bf16", "avx512f", "avx2")})


@lru_cache(maxsize=4)
def _features_at(path: str) -> CpuFeatures:
    try:
        return parse_cpuinfo(Path(path).read_text(errors="replace"))
    except OSError:
        return _features_from_torch()


def _features_from_torch() -> CpuFeatures:
    """Off Linux: torch's own probes (they ask CPUID, not the kernel)."""
    import torch

    def probe(name: str) -> bool:
        fn = getattr(torch.cpu, name, None)
        try:
            return bool(fn()) if fn is not None else False
        except RuntimeError:
            return False

    capability = torch.backends.cpu.get_cpu_capability()
    return CpuFeatures(
        amx_bf16=probe("_is_amx_tile_supported"),
        avx512_bf16=probe("_is_avx512_bf16_supported"),
        avx512f=capability.startswith("AVX512"),
        avx2=capability.startswith(("AVX2", "AVX512")),
    )


def cpu_model() -> str:
    """The CPU's model name from ``/proc/cpuinfo`` (what benchmarks and run records name)."""
    try:
        for line in CPUINFO.read_text(errors="replace").splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.processor() or "unknown CPU"


def cpu_features() -> CpuFeatures:
    return _features_at(str(CPUINFO))


def cpu_flags_line() -> str:
    """The first core's flags line, verbatim (what ``-march=native`` builds for: part of the
    native kernels' cache key); the processor's name off Linux."""
    try:
        for line in CPUINFO.read_text(errors="replace").splitlines():
            if line.startswith(("flags", "Features")):
                return line
    except OSError:
        pass
    import platform

    return platform.processor()


def auto_compute(device: str = "cpu") -> str:
    """THE ``auto`` decision: ``"bf16"`` or ``"fp32"``, for ``device`` ("cpu", "cuda", "cuda:1")."""
    kind = str(device).split(":", 1)[0]
    if kind == "cuda":
        import torch

        return "bf16" if torch.cuda.is_available() and torch.cuda.is_bf16_supported() else "fp32"
    if kind != "cpu":
        return "fp32"  # mps, xpu, ...: not measured; fp32 is correct everywhere
    return "bf16" if cpu_features().fast_bf16 else "fp32"


def resolve_translator_precision(precision: str, device: str = "cpu") -> str:
    """``auto`` -> bf16 where it is native, else fp32 computed ``fast`` (Winograd) on CPUs and
    ``fp32`` on GPUs (cuDNN picks its own conv algorithms); explicit precisions unchanged."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, not {precision!r}")
    if precision != "auto":
        return precision
    if auto_compute(device) == "bf16":
        return "bf16"
    return "fast" if str(device).split(":", 1)[0] == "cpu" else "fp32"


def resolve_training_precision(precision: str, device: str = "cpu") -> str:
    """``auto`` -> bf16 or fp32 autocast, the same decision as the translator's."""
    if precision not in TRAIN_PRECISIONS:
        raise ValueError(
            f"precision must be one of {', '.join(TRAIN_PRECISIONS)}, not {precision!r}"
        )
    return auto_compute(device) if precision == "auto" else precision
