"""submit_all: a worker's death while tasks are submitted is BrokenProcessPool, however it shows."""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

import pytest

from sketchify.pools import submit_all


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
