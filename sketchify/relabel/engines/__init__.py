"""Engines: where the parts of a plan run. One small interface, two engines.

``Engine.describe()`` loads T in a worker and says what it is (sha256, resolved precision);
``Engine.read_ahead(pipeline, seed, parts)`` may read parts before the workers run (local: while
they start);
``Engine.run(settings, parts)`` yields one ``PartResult`` per part as parts finish, in any
order; ``close()`` stops the workers. Engines start their workers when made, so the workers'
start-up (imports, T) overlaps the main process's planning. The bytes never depend on the
engine: a part is a pure function of its plan entry (docs/design.md, "Relabel").

* ``local``: one process with one worker, else a pool of forkserver processes on this machine.
* ``ray``: each part is a Ray task on a Ray cluster; OUT must be storage every node shares.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:  # this package is imported before the rest (engines/forkserver.py)
    from sketchify.pipeline import Pipeline
    from sketchify.relabel.plan import PartPlan
    from sketchify.relabel.shard_writer import PartResult
    from sketchify.relabel.worker import TranslatorInfo, TranslatorSpec, WorkerSettings


class Engine(Protocol):
    spec: TranslatorSpec | None  # T as the engine's workers load it (device included)

    def describe(self) -> TranslatorInfo: ...

    def read_ahead(self, pipeline: Pipeline, seed: int, parts: Sequence[PartPlan]) -> None: ...

    def run(self, settings: WorkerSettings, parts: Sequence[PartPlan]) -> Iterator[PartResult]: ...

    def close(self) -> None: ...


def make_engine(
    name: str, spec: TranslatorSpec | None, workers: int, address: str | None = None
) -> Engine:
    if name == "ray":
        from sketchify.relabel.engines.ray import RayEngine  # Ray is imported only here

        return RayEngine(spec, address, workers)
    from sketchify.relabel.engines.local import LocalEngine

    return LocalEngine(spec, workers)


__all__ = ["Engine", "make_engine"]
