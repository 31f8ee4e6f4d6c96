"""The local engine's forkserver, started as soon as a job can tell it will run a pool.

Two workers on two cores are only twice as fast as one if they start early: the forkserver
imports torch (about 3 s of CPU on a 2-core AVX2 EPYC) before it forks the first worker. So the
job starts it first thing (``prestart``), before the main process imports the readers and plans,
from what the config alone says (a local pool of at least two workers, an input holding more
than one file); the pool then forks its workers from it. Where the plan turns out to have a
single part the job runs in-process and stops the forkserver (``stop``), so an unneeded torch
import does not take CPU from the job or from whatever else runs on the machine.

This module imports nothing heavy: it runs before the rest of the package is imported.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sketchify.relabel.config import RelabelConfig

PRELOAD = ("sketchify.relabel.worker", "sketchify.episodes.reader", "sketchify.goals.augment")
TORCH_PRELOAD = ("torch", "sketchify.translate.translator")
_BEGIN, _END = "sketchify.relabel.engines._preload_begin", "sketchify.relabel.engines._preload_end"


def context(with_torch: bool) -> Any:
    """The pool's start method: forkserver (a fresh process that has imported torch and the
    worker module but run nothing), else spawn; never a fork of a process that may hold torch's
    thread pools."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    # T's modules too: each worker would otherwise import them itself (compiling them from
    # source where no bytecode is cached, e.g. PYTHONDONTWRITEBYTECODE), on the cores it shares
    modules = [*PRELOAD, *TORCH_PRELOAD] if with_torch else list(PRELOAD)
    # imported in order: the collector off while they import, their heap frozen after
    ctx.set_forkserver_preload([_BEGIN, *modules, _END])
    return ctx


def prestart(config: RelabelConfig) -> bool:
    """Start the forkserver now if the job will probably run a pool (a guess for speed only:
    the bytes never depend on it). Returns whether it started one."""
    from sketchify.relabel.config import usable_cores

    if config.engine != "local" or "forkserver" not in multiprocessing.get_all_start_methods():
        return False
    if config.workers == 1 or usable_cores() // config.threads < 2:
        return False
    if not _several_files(config.inputs):
        return False  # one recording: one part, run in-process
    context(config.needs_translator)
    from multiprocessing import forkserver

    forkserver.ensure_running()
    return True


def stop() -> None:
    """Stop this process's forkserver, if one runs (it may be importing torch: killed, not
    asked, since it reads its pipe only once it has imported everything)."""
    from multiprocessing import forkserver

    server = getattr(forkserver, "_forkserver", None)
    pid = getattr(server, "_forkserver_pid", None)  # CPython's private state (3.8+)
    if server is None or pid is None:
        return
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGKILL)
    with contextlib.suppress(Exception):
        server._stop()


def _several_files(inputs: Sequence[str]) -> bool:
    """Whether the inputs hold more than one file (stops at the second)."""
    seen = 0
    for raw in inputs:
        path = Path(raw)
        if not path.is_dir():
            seen += 1
        else:
            for _root, _dirs, files in os.walk(path):
                seen += sum(1 for f in files if not f.startswith("."))
                if seen > 1:
                    break
        if seen > 1:
            return True
    return False
