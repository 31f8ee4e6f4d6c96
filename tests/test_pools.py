"""submit_all and worker_pool: a dead worker is BrokenProcessPool however it shows, and no error leaves a worker behind."""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

import pytest

from sketchify.pools import finished, submit_all, worker_pool


def _exit_now() -> None:
    os._exit(1)


class _ClosedWakeUp:
    """A pool whose manager thread has closed its wake-up pipe (the race submit_all covers)."""

    def submit(self, fn, *args):
        raise OSError("handle is closed")


def test_a_closed_wake_up_pipe_is_a_broken_pool():
    with pytest.raises(BrokenProcessPool, match="handle is closed"):
        submit_all(_ClosedWakeUp(), print, [(1,), (2,)])


def test_submitting_to_a_pool_whose_worker_died_raises_broken_pool():
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        (dead,) = submit_all(pool, _exit_now, [()])
        with pytest.raises(BrokenProcessPool):
            dead.result(timeout=60)
        with pytest.raises(BrokenProcessPool):
            submit_all(pool, print, [(1,)])


def test_an_error_in_the_block_kills_a_busy_worker_instead_of_waiting_for_it():
    import time

    start = time.monotonic()
    with pytest.raises(RuntimeError, match="stop"), worker_pool(1, multiprocessing.get_context("spawn")) as pool:
        pool.submit(time.sleep, 60)  # handed to the worker's queue: cancel_futures cannot take it back
        time.sleep(0.5)
        raise RuntimeError("stop")
    assert time.monotonic() - start < 30


class _Exited:
    exitcode = -9


class _PoolWithADeadWorker:
    """What the executor's manager thread would fail to notice: a worker gone, its task pending."""

    _processes = {4242: _Exited()}  # noqa: RUF012


def test_finished_notices_a_dead_worker_by_itself():
    from concurrent.futures import Future

    never = Future()
    with pytest.raises(BrokenProcessPool, match="exited"):
        list(finished(_PoolWithADeadWorker(), [never], poll_s=0.05))


def test_finished_yields_in_order_or_as_they_finish():
    import time

    with worker_pool(2, multiprocessing.get_context("spawn")) as pool:
        slow, fast = submit_all(pool, time.sleep, [(1.5,), (0,)])
        assert list(finished(pool, [slow, fast], ordered=True)) == [slow, fast]
        slow, fast = submit_all(pool, time.sleep, [(1.5,), (0,)])
        assert list(finished(pool, [slow, fast])) == [fast, slow]


class _SpawnFailsAfterADeath(_PoolWithADeadWorker):
    """The executor starting a worker on demand after the manager closed the pipes it inherits."""

    def submit(self, fn, *args):
        raise ValueError("bad value(s) in fds_to_keep")


class _SubmitBugWithLiveWorkers:
    _processes = {}  # noqa: RUF012

    def submit(self, fn, *args):
        raise ValueError("a bug of ours, not a death")


def test_a_spawn_failure_after_a_death_is_a_broken_pool_and_other_value_errors_are_not():
    with pytest.raises(BrokenProcessPool, match="fds_to_keep"):
        submit_all(_SpawnFailsAfterADeath(), print, [(1,)])
    with pytest.raises(ValueError, match="a bug of ours"):
        submit_all(_SubmitBugWithLiveWorkers(), print, [(1,)])
