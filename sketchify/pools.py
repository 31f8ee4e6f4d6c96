"""Process pools whose dead workers are errors, not hangs (relabel, eval, sim record).

``concurrent.futures.ProcessPoolExecutor``, not ``multiprocessing.Pool``: a Pool worker killed while
it waits for a task dies holding the task queue's lock, and ``Pool.terminate()`` then waits for
that lock forever; the executor notices a death (the process sentinel), fails every pending future
with ``BrokenProcessPool`` and terminates the other workers.

Two guards on top of the executor (CPython 3.11's). Its manager thread marks the pool broken
without the lock ``submit`` holds, so a ``submit`` racing a worker's death can start a new worker
(the spawn context starts them on demand) after the others were terminated: that worker is never
terminated, waits for tasks forever, and the interpreter, which joins its children at exit, waits
for it (the likely cause of a ``sim record`` hang seen once in CI); or the start fails on the pipes just closed
(``OSError``, ``ValueError: bad value(s) in fds_to_keep``). ``worker_pool`` kills every worker,
late ones included, when its block raises, and ``submit_all`` turns those start failures into
``BrokenProcessPool``. ``finished`` waits for results with a watchdog of its own: a worker that
has exited is ``BrokenProcessPool`` within half a second, whatever the manager thread saw.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any


def usable_cores() -> int:
    """The cores this process may run on (its affinity mask; the machine's count elsewhere)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def submit_all(pool: ProcessPoolExecutor, fn: Callable[..., Any], calls: Iterable[tuple]) -> list[Future]:
    """``pool.submit(fn, *args)`` for each ``args`` of ``calls``. A worker that dies while they are
    being submitted is ``BrokenProcessPool`` here too: the executor's manager thread may already
    have closed its wake-up pipe, and ``submit`` then raises ``OSError: handle is closed``; or it
    has closed the pipes a worker started on demand inherits, and ``submit`` raises ``ValueError:
    bad value(s) in fds_to_keep`` (seen in CI; a ValueError with every worker alive is re-raised)."""
    try:
        return [pool.submit(fn, *args) for args in calls]
    except OSError as err:
        raise BrokenProcessPool(f"a worker died while tasks were submitted ({err})") from err
    except ValueError as err:
        if not (getattr(pool, "_broken", False) or _a_worker_exited(pool)):
            raise
        raise BrokenProcessPool(f"a worker died while tasks were submitted ({err})") from err


def finished(pool: ProcessPoolExecutor, futures: list[Future], ordered: bool = False,
             poll_s: float = 0.5) -> Iterator[Future]:
    """``futures`` as they finish (``ordered``: in their order), each done. A worker that exited
    before they all finished is ``BrokenProcessPool`` within ``poll_s``."""
    remaining = set(futures)
    index = {f: i for i, f in enumerate(futures)}
    head = 0  # ordered: the first future not yet yielded
    while remaining:
        done, _ = wait(remaining, timeout=poll_s, return_when=FIRST_COMPLETED)
        if not done and _a_worker_exited(pool):
            raise BrokenProcessPool("a worker process exited while its tasks were pending")
        remaining -= done
        if not ordered:
            yield from sorted(done, key=index.__getitem__)
            continue
        while head < len(futures) and futures[head].done():
            yield futures[head]
            head += 1


def _workers(pool: ProcessPoolExecutor) -> list[Any]:
    """The executor's worker processes (it keeps them in ``_processes``; None once shut down)."""
    return list((getattr(pool, "_processes", None) or {}).values())


def _a_worker_exited(pool: ProcessPoolExecutor) -> bool:
    return any(p.exitcode is not None for p in _workers(pool))


def kill_workers(pool: ProcessPoolExecutor) -> None:
    """SIGKILL every worker process of ``pool``."""
    for process in _workers(pool):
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
