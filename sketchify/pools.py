"""Process pools whose dead workers are errors, not hangs (relabel, eval, sim record).

``concurrent.futures.ProcessPoolExecutor``, not ``multiprocessing.Pool``: a Pool worker killed while
it waits for a task dies holding the task queue's lock, and ``Pool.terminate()`` then waits for
that lock forever; the executor notices a death (the process sentinel), fails every pending future
with ``BrokenProcessPool`` and terminates the other workers.

Two guards on top of the executor. ``finished`` waits for results with a watchdog of its own: a
worker process that has exited is ``BrokenProcessPool`` at once, without relying on the executor's
manager thread to notice (a ``sim record`` run hung once in CI after a worker was killed as it
started; the cause was not found). ``worker_pool`` kills the workers when its block raises, so an
error or Ctrl-C does not wait for the tasks they are running.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any


def submit_all(pool: ProcessPoolExecutor, fn: Callable[..., Any], calls: Iterable[tuple]) -> list[Future]:
    """``pool.submit(fn, *args)`` for each ``args`` of ``calls``. A worker that dies while they are
    being submitted is ``BrokenProcessPool`` here too: the executor's manager thread may already
    have closed its wake-up pipe, and ``submit`` then raises ``OSError: handle is closed``, or
    starting a worker that was killed at once raises ``BrokenPipeError``."""
    try:
        return [pool.submit(fn, *args) for args in calls]
    except OSError as err:
        raise BrokenProcessPool(f"a worker died while tasks were submitted ({err})") from err


def finished(pool: ProcessPoolExecutor, futures: list[Future], ordered: bool = False,
             poll_s: float = 0.5) -> Iterator[Future]:
    """``futures`` as they finish (``ordered``: in their order), each done. A worker that exited
    before they all finished is ``BrokenProcessPool`` within ``poll_s``."""
    remaining = set(futures)
    index = {f: i for i, f in enumerate(futures)}
    queue = list(futures)
    while remaining:
        done, _ = wait(remaining, timeout=poll_s, return_when=FIRST_COMPLETED)
        if not done and _a_worker_exited(pool):
            raise BrokenProcessPool("a worker process exited while its tasks were pending")
        remaining -= done
        if not ordered:
            yield from sorted(done, key=index.__getitem__)
            continue
        while queue and queue[0].done():
            yield queue.pop(0)


def _a_worker_exited(pool: ProcessPoolExecutor) -> bool:
    processes = getattr(pool, "_processes", None) or {}
    return any(p.exitcode is not None for p in list(processes.values()))


def kill_workers(pool: ProcessPoolExecutor) -> None:
    """SIGKILL every worker process of ``pool`` (the executor keeps them in ``_processes``)."""
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        with contextlib.suppress(Exception):
            process.kill()


@contextlib.contextmanager
def worker_pool(workers: int, mp_context: Any, initializer: Callable[..., Any] | None = None,
                initargs: tuple = ()) -> Iterator[ProcessPoolExecutor]:
    """A ``ProcessPoolExecutor`` that is shut down on leaving, its workers killed first when the
    block raised (an error, a dead worker, Ctrl-C): a worker mid-task is not waited for, and none
    is left waiting for tasks that will never come."""
    pool = ProcessPoolExecutor(workers, mp_context=mp_context, initializer=initializer, initargs=initargs)
    try:
        yield pool
    except BaseException:
        kill_workers(pool)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
