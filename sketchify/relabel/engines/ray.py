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
import time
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
# A task whose worker process or node dies is run again by Ray on the nodes left, this many
# times: a part is safe to run twice (shard_writer.py: attempt files, one rename). An exception
# the task raises is not retried: it is about the task's input or OUT, the same on any node.
TASK_RETRIES = 3
# With no live node able to run a task (every node lost), the driver gives up after this long
# (counted from when Ray has marked the last one dead: its health checks, 3 s x 5 by default),
# rather than wait for nodes that may never come back; --resume finishes the job later.
NO_NODE_TIMEOUT_S = 30.0
_POLL_S = 1.0  # how often the driver looks at the nodes while no task finishes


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
        self._need = {"CPU": threads, "GPU": 1 if gpus and spec is not None else 0}
        options = {"num_cpus": threads, "num_gpus": self._need["GPU"],
                   "max_retries": TASK_RETRIES, "retry_exceptions": False}
        self._part = ray.remote(**options)(_part_in)
        self._describe = ray.remote(**options)(_describe_in)
        self._pending: list[Any] = []
        self._no_node_since: float | None = None

    def describe(self) -> TranslatorInfo:
        ref = self._describe.remote(os.getcwd(), self.spec)
        while not self._ray.wait([ref], num_returns=1, timeout=_POLL_S)[0]:
            self._check_nodes()
        return self._get(ref)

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
            done, self._pending = ray.wait(self._pending, num_returns=1, timeout=_POLL_S)
            if not done:
                self._check_nodes()
                continue
            yield self._get(done[0])

    def _check_nodes(self) -> None:
        """Raise once no live node has been able to run a task for NO_NODE_TIMEOUT_S. Ray
        retries a lost node's tasks on the nodes left, and waits (forever) for one to join when
        none is left."""
        if self._live_slots():
            self._no_node_since = None
            return
        now = time.monotonic()
        if self._no_node_since is None:
            self._no_node_since = now
        elif now - self._no_node_since >= NO_NODE_TIMEOUT_S:
            raise RelabelError(
                f"--engine ray: no live Ray node can run a part (every node with "
                f"{self._need['CPU']} CPU{'s' if self._need['CPU'] > 1 else ''}"
                f"{' and a GPU' if self._need['GPU'] else ''} is gone) for {NO_NODE_TIMEOUT_S:.0f} s; "
                "rerun with --resume once the cluster has nodes again"
            )

    def _live_slots(self) -> int:
        """Live nodes whose resources fit one task (a node Ray has not yet marked dead counts)."""
        try:
            nodes = self._ray.nodes()
        except Exception:  # the head itself unreachable: no node can be reached either
            return 0
        return sum(
            1 for n in nodes
            if n.get("Alive") and all(n.get("Resources", {}).get(k, 0) >= v for k, v in self._need.items())
        )  # fmt: skip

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
