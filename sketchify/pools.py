"""Process pools whose dead workers are errors, not hangs (relabel, eval, sim record).

``concurrent.futures.ProcessPoolExecutor``, not ``multiprocessing.Pool``: a Pool worker killed while
it waits for a task dies holding the task queue's lock, and ``Pool.terminate()`` then waits for
that lock forever; the executor notices a death (the process sentinel), fails every pending future
with ``BrokenProcessPool`` and terminates the other workers.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any


def submit_all(pool: ProcessPoolExecutor, fn: Callable[..., Any], calls: Iterable[tuple]) -> list[Future]:
    """``pool.submit(fn, *args)`` for each ``args`` of ``calls``. A worker that dies while they are
    being submitted is ``BrokenProcessPool`` here too: the executor's manager thread may already
    have closed its wake-up pipe, and ``submit`` then raises ``OSError: handle is closed``."""
    try:
        return [pool.submit(fn, *args) for args in calls]
    except OSError as err:
        raise BrokenProcessPool(f"a worker died while tasks were submitted ({err})") from err
