"""The Ray engine: each part of the plan is a Ray task (``pip install -e ".[ray]"``).

The driver (this process) plans, writes the manifest and joins finished parts into shards, as
with the local engine; tasks write their parts into OUT, which must be a path every node sees
(shared storage). T is loaded once per Ray worker process (the worker module's cache outlives a
task) and runs on a GPU when the cluster has them (``num_gpus=1`` per task). Running it:
docs/relabel.md.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
from collections.abc import Iterator, Sequence
from typing import Any

from sketchify.pipeline import Pipeline
from sketchify.relabel.errors import RelabelError
from sketchify.relabel.plan import PartPlan
from sketchify.relabel.shard_writer import PartResult
from sketchify.relabel.worker import (
    TranslatorInfo,
    TranslatorSpec,
    WorkerSettings,
    describe_translator,
    run_part,
)

# Parts in flight per CPU the tasks can use: enough to keep every worker busy, few enough that
# a Ctrl-C or a failure has little to cancel.
_IN_FLIGHT_PER_SLOT = 2


def _part_in(cwd: str, settings: WorkerSettings, part: PartPlan) -> PartResult:
    """A part, run where relative input and output paths mean what they mean to the driver
    (the shared storage is mounted at the same place on every node)."""
    _enter(cwd)
    return run_part(settings, part)


def _describe_in(cwd: str, spec: TranslatorSpec | None) -> TranslatorInfo:
    _enter(cwd)
    return describe_translator(spec)


def _enter(cwd: str) -> None:
    if os.getcwd() != cwd:
        try:
            os.chdir(cwd)
        except OSError as err:
            raise RelabelError(
                f"{cwd}: the driver's directory is not on this Ray node ({err.strerror}); "
                "OUT and the inputs must be on storage every node mounts at the same path"
            ) from None


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise RelabelError(
            '--engine ray needs Ray: pip install -e ".[ray]" (or pip install ray)'
        ) from None
    return ray


class RayEngine:
    def __init__(self, spec: TranslatorSpec | None, address: str | None, workers: int) -> None:
        ray = self._ray = _import_ray()
        self._owns = not ray.is_initialized()  # started here: shut down in close()
        if self._owns:
            try:
                ray.init(
                    address=address,
                    num_cpus=None if address else workers,
                    include_dashboard=False,
                    log_to_driver=False,
                    configure_logging=False,
                )
            except Exception as err:  # ConnectionError, a bad address, ...
                where = address or "a local Ray instance"
                raise RelabelError(f"--engine ray: cannot start or join {where}: {err}") from err
        resources = ray.cluster_resources()
        gpus = int(resources.get("GPU", 0))
        threads = spec.threads if spec is not None else 1
        self.slots = max(1, int(resources.get("CPU", 1)) // threads)
        self.spec = spec if spec is None or not gpus else dataclasses.replace(spec, device="cuda")
        options = {"num_cpus": threads, "num_gpus": 1 if gpus and spec is not None else 0}
        self._part = ray.remote(**options)(_part_in)
        self._describe = ray.remote(**options)(_describe_in)
        self._pending: list[Any] = []

    def describe(self) -> TranslatorInfo:
        return self._get(self._describe.remote(os.getcwd(), self.spec))

    def read_ahead(self, pipeline: Pipeline, seed: int, parts: Sequence[PartPlan]) -> None:
        """Nothing: tasks read their own parts, on whichever node runs them."""

    def run(self, settings: WorkerSettings, parts: Sequence[PartPlan]) -> Iterator[PartResult]:
        ray = self._ray
        settings_ref = ray.put(settings)
        cwd = os.getcwd()
        todo = list(parts)
        todo.reverse()
        limit = self.slots * _IN_FLIGHT_PER_SLOT
        while todo or self._pending:
            while todo and len(self._pending) < limit:
                self._pending.append(self._part.remote(cwd, settings_ref, todo.pop()))
            done, self._pending = ray.wait(self._pending, num_returns=1)
            yield self._get(done[0])

    def close(self) -> None:
        for ref in self._pending:
            with contextlib.suppress(Exception):
                self._ray.cancel(ref, force=True)
        self._pending = []
        if self._owns and self._ray.is_initialized():
            self._ray.shutdown()

    def _get(self, ref: Any) -> Any:
        """``ray.get``, with a task's own error (a SketchifyError) raised as itself and a lost
        worker as the local engine says it."""
        ray = self._ray
        try:
            return ray.get(ref)
        except ray.exceptions.RayTaskError as err:
            cause = getattr(err, "cause", None)
            if isinstance(cause, Exception):
                raise cause from None
            raise RelabelError(f"a Ray task failed: {err}") from None
        except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError) as err:
            raise RelabelError(
                f"Ray worker died (killed, or out of memory?): {type(err).__name__}; rerun with --resume"
            ) from None
