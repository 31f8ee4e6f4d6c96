"""What ``sketchify relabel`` is asked to do: one frozen config, validated once at the edge."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

from sketchify.hardware import PRECISIONS
from sketchify.pipeline import Pipeline
from sketchify.pools import usable_cores
from sketchify.relabel.errors import RelabelError

log = logging.getLogger("sketchify")

ENGINES = ("local", "ray")
TRANSLATOR_KINDS = ("line", "color")  # goal kinds built from T(goal) (augment.needs_translator)


@dataclass(frozen=True)
class RelabelConfig:
    """Everything ``sketchify relabel`` was asked to do."""

    inputs: tuple[str, ...]
    out: str
    pipeline: Pipeline = field(default_factory=Pipeline)
    translator: str | None = None  # checkpoint path; None: the bundled default
    workers: int | None = None  # None: the number of usable cores (local engine)
    seed: int = 0
    episodes_per_shard: int | None = None  # None: pipeline.output.episodes_per_shard
    precision: str = "auto"  # one of sketchify.hardware.PRECISIONS
    batch_size: int = 8  # goal frames per translator call, and episodes per work unit
    # torch threads per worker. Part of the output's identity, like the seed: the translator's
    # float reductions are split by thread, so 1 and 2 threads can differ by one grey level.
    # Fixed here (never derived from the worker count) so --workers does not change the bytes.
    threads: int = 1
    resume: bool = False
    overwrite: bool = False
    progress: bool = True
    engine: str = "local"  # "local" (a process pool) | "ray"
    address: str | None = None  # Ray: "auto", "ray://host:port", host:port; None: a local Ray

    def __post_init__(self) -> None:
        if self.precision not in PRECISIONS:
            raise RelabelError(f"precision {self.precision!r}: must be one of {', '.join(PRECISIONS)}")
        if self.workers is not None and self.workers < 1:
            raise RelabelError(f"workers = {self.workers}: must be >= 1")
        if self.episodes_per_shard is not None and self.episodes_per_shard < 1:
            raise RelabelError(f"episodes_per_shard = {self.episodes_per_shard}: must be >= 1")
        if self.threads < 1:
            raise RelabelError(f"threads = {self.threads}: must be >= 1")
        if self.batch_size < 1:
            raise RelabelError(f"batch_size = {self.batch_size}: must be >= 1")
        if self.resume and self.overwrite:
            raise RelabelError("give either --resume or --overwrite, not both")
        if self.engine not in ENGINES:
            raise RelabelError(f"engine {self.engine!r}: must be one of {', '.join(ENGINES)}")
        if self.address is not None and self.engine != "ray":
            raise RelabelError("--address is for --engine ray")

    @property
    def needs_translator(self) -> bool:
        """Whether any goal kind the mix can draw is built from T."""
        return any(k in TRANSLATOR_KINDS and p > 0 for k, p in self.pipeline.goal.mix.items())

    @property
    def shard_size(self) -> int:
        return self.episodes_per_shard or self.pipeline.output.episodes_per_shard


def worker_count(config: RelabelConfig) -> int:
    """Workers such that workers x threads <= cores (a larger --workers is capped, with a note)."""
    fit = max(1, usable_cores() // config.threads)
    if config.workers is None:
        return fit
    if config.workers > fit:
        log.info(
            "%d workers x %d threads > %d cores: using %d workers",
            config.workers, config.threads, usable_cores(), fit,
        )  # fmt: skip
        return fit
    return config.workers


def parse_mix(text: str) -> dict[str, float]:
    """``"line=0.4,color=0.2,sobel=0.2,image=0.2"`` -> dict (validated later by GoalConfig)."""
    mix: dict[str, float] = {}
    for part in text.split(","):
        name, sep, value = part.partition("=")
        name = name.strip()
        if not sep or not name:
            raise RelabelError(f"--goal-mix {text!r}: expected kind=weight[,kind=weight...]")
        try:
            mix[name] = float(value)
        except ValueError:
            raise RelabelError(f"--goal-mix {text!r}: {value.strip()!r} is not a number") from None
    return mix
