"""Fake CPUs for the precision tests: /proc/cpuinfo flag lines the one detector reads."""

from __future__ import annotations

from pathlib import Path

import pytest

from sketchify import hardware

BASE = "fpu sse sse2 ssse3 sse4_1 sse4_2 avx fma"
CPUS = {  # /proc/cpuinfo flag lines of the project's machines, cut to what matters
    "sapphire-rapids": f"{BASE} avx2 avx512f avx512_bf16 amx_bf16 amx_tile",
    "cooper-lake": f"{BASE} avx2 avx512f avx512_vnni avx512_bf16",
    "xeon-avx512": f"{BASE} avx2 avx512f avx512dq avx512bw",
    "epyc-avx2": f"{BASE} avx2 sse4a",
}
EXPECTED = {"sapphire-rapids": "bf16", "cooper-lake": "bf16", "xeon-avx512": "fp32", "epyc-avx2": "fp32"}


def fake_cpu(monkeypatch: pytest.MonkeyPatch, tmp_path: Path, flags: str) -> None:
    """Point the one detector at a two-core cpuinfo with these flags."""
    path = tmp_path / f"cpuinfo-{abs(hash(flags))}"
    path.write_text("".join(f"processor\t: {i}\nflags\t\t: {flags}\n\n" for i in range(2)))
    monkeypatch.setattr(hardware, "CPUINFO", path)
