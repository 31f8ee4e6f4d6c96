"""The local engine: in-process with one worker, else a pool of forkserver processes.

Workers come from a forkserver (``forkserver.py``: a fresh process that has imported torch and
the worker module but run nothing, so each worker starts without paying for the imports again;
the job starts it before it plans). Each worker loads T in its initializer, while the
main process plans. Workers die with the main process (a pidfd of it watched by a thread in
each: their parent is the forkserver; ``PR_SET_PDEATHSIG`` for spawned ones), and the forkserver
with them, so after a ``kill -9`` no orphan is still writing into OUT when ``--resume`` starts,
nor holding memory (before, the server and its workers stayed: ~650 MB a killed run).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import pickle
import select
import shutil
import signal
import sys
import tempfile
import threading
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from sketchify.pipeline import Pipeline
from sketchify.pools import finished, kill_workers, submit_all
from sketchify.relabel.engines import forkserver
from sketchify.relabel.errors import RelabelError
from sketchify.relabel.plan import PartPlan, RecordingPlan
from sketchify.relabel.shard_writer import PartResult
from sketchify.relabel.worker import (
    TranslatorInfo,
    TranslatorSpec,
    WorkerSettings,
    describe_translator,
    header_info,
    load_translator,
    read_part,
    run_part,
)

log = logging.getLogger("sketchify")


class LocalEngine:
    def __init__(self, spec: TranslatorSpec | None, workers: int) -> None:
        self.spec = spec
        self.workers = workers
        # A worker that dies (killed, out of memory) stops the job (sketchify/pools.py).
        self._pool: ProcessPoolExecutor | None = None
        self._described: list[Future] = []
        self._starter: threading.Thread | None = None
        self._start_error: BaseException | None = None
        self._read: dict[tuple[int, int], str] = {}  # parts read ahead: (shard, index) -> file
        self._read_dir: str | None = None
        if workers == 1:
            forkserver.stop()  # started early for a pool this job turned out not to need
        else:
            ctx = forkserver.context(spec is not None)
            self._pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_init,
                                             initargs=(spec, os.getpid()))
            # One call per worker starts them all (the executor starts forkserver workers on
            # demand), so each loads T while this process plans and reads ahead; the first
            # answer says the workers run. From a thread: starting a forkserver worker waits
            # until the forkserver has imported torch (a second or more), and this process
            # has reading to do meanwhile.
            self._starter = threading.Thread(target=self._start_workers, name="sketchify-workers",
                                             daemon=True)
            self._starter.start()

    def _start_workers(self) -> None:
        assert self._pool is not None
        try:
            self._described = submit_all(self._pool, describe_translator, [(self.spec,)] * self.workers)
        except BaseException as err:  # re-raised by describe(), in the main thread
            self._start_error = err

    def _started(self) -> list[Future]:
        """The workers' first calls, once they are all submitted (re-raises a failed start)."""
        if self._starter is not None:
            self._starter.join()
            self._starter = None
        if self._start_error is not None:
            with _worker_deaths():
                raise self._start_error
        return self._described

    def describe(self) -> TranslatorInfo:
        if self._pool is None:  # in-process: torch only once a goal needs T
            return (self.spec and header_info(self.spec)) or describe_translator(self.spec)
        done, _ = wait(self._started(), return_when=FIRST_COMPLETED)
        with _worker_deaths():
            return next(iter(done)).result()

    def _workers_up(self) -> bool:
        if self._starter is not None and self._starter.is_alive():
            return False
        return any(f.done() for f in self._described) or self._start_error is not None

    def read_ahead(self, pipeline: Pipeline, seed: int, parts: Sequence[PartPlan]) -> None:
        """Until the first worker is up, read parts here, from the plan's end, and make the
        samples of their goals that need no T.

        The forkserver imports torch before it forks a worker (seconds), and this process has
        nothing else to do then: the core it runs on would idle. A worker given such a part
        replays what was read (the same episodes and failures, in the same order) instead of
        reading it. Only parts of small recordings: their frames wait in memory here. Once the
        workers run, this process reads nothing (two cores: it would take a worker's)."""
        if self._pool is None:
            return
        for part in reversed(parts):
            if self._workers_up():
                break
            if not all(_small(r) for r in part.recordings):
                continue
            if self._read_dir is None:
                self._read_dir = tempfile.mkdtemp(prefix="sketchify-read-ahead-")
            path = os.path.join(self._read_dir, f"{part.shard:06d}.{part.index:04d}.pickle")
            ahead = read_part(part, pipeline, seed)
            with open(path, "wb") as f:
                pickle.dump(ahead, f, protocol=pickle.HIGHEST_PROTOCOL)
            self._read[part.shard, part.index] = path
        log.debug("read %d of %d parts before the first worker ran", len(self._read), len(parts))

    def run(self, settings: WorkerSettings, parts: Sequence[PartPlan]) -> Iterator[PartResult]:
        if self._pool is None:
            for part in parts:
                yield run_part(settings, part)
            return
        self._started()
        with _worker_deaths():
            calls = [(settings, p, self._read.get((p.shard, p.index))) for p in parts]
            for future in finished(self._pool, submit_all(self._pool, run_part, calls)):  # as they finish
                yield future.result()

    def close(self) -> None:
        if self._starter is not None:  # a worker it starts after the kill would be left running
            self._starter.join()
            self._starter = None
        pool, self._pool = self._pool, None
        if pool is not None:
            # Kill, not wait: close() runs on errors and Ctrl-C, when a worker may be mid-part
            # (the job removes its temp files).
            kill_workers(pool)
            pool.shutdown(wait=True, cancel_futures=True)
            # The forkserver would otherwise exit only once this process has, through a whole
            # interpreter shutdown with torch loaded (~0.4 s), holding this process's stdout and
            # stderr: a caller that reads them (a pipe, a test, a benchmark) waits for it.
            forkserver.stop()
        if self._read_dir is not None:
            shutil.rmtree(self._read_dir, ignore_errors=True)
            self._read_dir = None



@contextlib.contextmanager
def _worker_deaths() -> Iterator[None]:
    """A worker that died (killed, out of memory) is an error; the executor has stopped the
    others (--resume redoes the unfinished shards)."""
    try:
        yield
    except BrokenProcessPool:
        raise RelabelError("a worker process died (killed, or out of memory?); rerun with --resume") from None


# Read ahead only recordings this small (their frames are held in memory while read).
READ_AHEAD_MAX_BYTES = 16 << 20


def _small(rec: RecordingPlan) -> bool:
    """A single file of at most READ_AHEAD_MAX_BYTES (a directory -- ROS 2 bag, LeRobot -- or
    a file gone: its worker reads it)."""
    try:
        return rec.episodes is None and os.path.isfile(rec.path) and os.path.getsize(rec.path) <= READ_AHEAD_MAX_BYTES
    except OSError:
        return False


def _worker_init(spec: TranslatorSpec | None, main_pid: int = 0) -> None:
    _die_with_parent(main_pid)
    # The main process owns Ctrl-C: it stops the pool and removes temp files.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if spec is not None:
        os.environ["OMP_NUM_THREADS"] = str(spec.threads)
        # Warm up while the main process plans; a bad checkpoint is reported by describe()
        # (raising here would make the pool start workers again and again).
        with contextlib.suppress(Exception):
            load_translator(spec)


def _die_with_parent(main_pid: int = 0) -> None:
    """Ask Linux to SIGKILL this worker when its parent dies, and end it when the main process
    does. Under the forkserver a worker's parent is the server, not the main process, and after
    a ``kill -9`` of the main process the server and both workers stayed (measured), so a
    daemon thread also waits on a pidfd of the main process (Linux >= 5.3) and exits with it."""
    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(Exception):
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, signal.SIGKILL)
        if os.getppid() == 1:  # the parent died before prctl took effect
            os._exit(1)
    if not main_pid or main_pid == os.getppid() or not hasattr(os, "pidfd_open"):
        return  # a spawned worker: its parent is the main process, PR_SET_PDEATHSIG suffices
    try:
        fd = os.pidfd_open(main_pid)
    except ProcessLookupError:
        os._exit(1)  # the main process is gone already
    except OSError:
        return  # no pidfds here (an old kernel, a sandbox): the forkserver's own watch remains
    threading.Thread(target=_exit_with, args=(fd,), name="main-watch", daemon=True).start()


def _exit_with(pidfd: int) -> None:
    select.select([pidfd], [], [])  # readable once the process has exited
    os._exit(1)
