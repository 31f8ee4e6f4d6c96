"""The local engine: in-process with one worker, else a pool of forkserver processes.

Workers come from a forkserver (a fresh process that has imported torch and the worker module
but run nothing, so each worker starts without paying for the imports again; never a fork of a
process that may hold torch's thread pools). Each worker loads T in its initializer, while the
main process plans. Workers die with the main process (Linux ``PR_SET_PDEATHSIG``), so after a
``kill -9`` no orphan is still writing into OUT when ``--resume`` starts.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing
import os
import queue as queue_mod
import signal
import sys
from collections.abc import Iterator, Sequence
from typing import Any

from sketchify.relabel.errors import RelabelError
from sketchify.relabel.plan import PartPlan
from sketchify.relabel.shard_writer import PartResult
from sketchify.relabel.worker import (
    TranslatorInfo,
    TranslatorSpec,
    WorkerSettings,
    describe_translator,
    load_translator,
    run_part,
)

_POLL_S = 0.2


class LocalEngine:
    def __init__(self, spec: TranslatorSpec | None, workers: int) -> None:
        self.spec = spec
        self.workers = workers
        self._pool: Any = None
        self._pids: set[int] = set()
        self._queue: Any = None
        if workers > 1:
            ctx = _mp_context(spec is not None)
            self._queue = ctx.SimpleQueue()
            self._pool = ctx.Pool(workers, initializer=_worker_init, initargs=(spec, self._queue))

    def describe(self) -> TranslatorInfo:
        if self._pool is None:
            return describe_translator(self.spec)
        return self._pool.apply(describe_translator, (self.spec,))

    def run(self, settings: WorkerSettings, parts: Sequence[PartPlan]) -> Iterator[PartResult]:
        if self._pool is None:
            for part in parts:
                yield run_part(settings, part)
            return
        pending = self._pool.imap_unordered(_task, [(settings, p) for p in parts], chunksize=1)
        for _ in parts:
            while True:
                self._collect_pids()
                try:
                    result = pending.next(timeout=_POLL_S)
                    break
                except multiprocessing.TimeoutError:
                    self._check_alive()
            yield result

    def close(self) -> None:
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.terminate()  # kills the workers; the job removes their temp files
            pool.join()

    def _collect_pids(self) -> None:
        with contextlib.suppress(OSError, EOFError, queue_mod.Empty):
            while not self._queue.empty():
                self._pids.add(self._queue.get())

    def _check_alive(self) -> None:
        """A worker that dies mid-task (killed, out of memory) loses its task: multiprocessing.Pool
        would wait for it forever, so stop with an error instead (--resume redoes the shard)."""
        for pid in self._pids:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                raise RelabelError(
                    f"worker process {pid} died (killed, or out of memory?); rerun with --resume"
                ) from None
            except PermissionError:  # pragma: no cover - the pid was reused by another user
                pass


def _task(args: tuple[WorkerSettings, PartPlan]) -> PartResult:
    return run_part(*args)


def _worker_init(spec: TranslatorSpec | None, pids: Any) -> None:
    _die_with_parent()
    # The main process owns Ctrl-C: it stops the pool and removes temp files.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    pids.put(os.getpid())
    if spec is not None:
        os.environ["OMP_NUM_THREADS"] = str(spec.threads)
        # Warm up while the main process plans; a bad checkpoint is reported by describe()
        # (raising here would make the pool start workers again and again).
        with contextlib.suppress(Exception):
            load_translator(spec)


def _die_with_parent() -> None:
    """Ask Linux to SIGKILL this worker when its parent dies."""
    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(Exception):
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, signal.SIGKILL)
        if os.getppid() == 1:  # the parent died before prctl took effect
            os._exit(1)


def _mp_context(with_torch: bool) -> Any:
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    preload = ["sketchify.relabel.worker", "sketchify.episodes", "sketchify.relabel.augment"]
    ctx.set_forkserver_preload([*preload, "torch"] if with_torch else preload)
    return ctx
