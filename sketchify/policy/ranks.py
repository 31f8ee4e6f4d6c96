"""A data-parallel run whose rank dies: ended in seconds with one line naming the rank.

Without this, a rank killed mid-run (``kill -9``, the out-of-memory killer) leaves the others
in a collective: gloo fails it with a multi-line error, or (a rank stopped rather than gone,
NCCL) waits up to torch's 30-minute default. So:

* every rank learns each rank's host and pid once, at set-up (``all_gather_object``);
* a daemon thread waits on a pidfd of each other rank on the same host (readable the moment it
  exits) and, when one exits before the run's end, writes ``rank R (pid P on HOST) exited
  mid-run ...`` to stderr and ends this rank with exit code 1 (torchrun then ends with 1 too);
* every collective times out after ``COLLECTIVE_TIMEOUT_S`` (a rank on another host that hangs
  or vanishes, where no pidfd can watch it).

That line must come first and alone, and two things race it (seen on a loaded 2-core machine):
torchrun's agent, which SIGTERMs the other ranks 0.1 s after one fails, and this rank's own
collective, which fails as the dead rank's socket closes and would be printed as an internal
error. So SIGTERM is caught (its wakeup fd wakes the watch thread even while the main thread
is inside a collective), and while armed, the first write to ``sys.stderr`` after a rank has
exited is replaced by the line (the watch thread may not have run yet).

``disarm`` is called between the two barriers of the run's end: once every rank has reached
the first, one that exits is finishing, not failing. ``--resume`` continues from the last
checkpoint (docs/design.md, "Faults").
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import socket
import sys
import threading
from dataclasses import dataclass, field
from datetime import timedelta
from typing import Any

# Longest a collective may wait for the other ranks: longer than anything one rank does alone
# between two of them (rank 0 writing a checkpoint, the first batch's decoding), far shorter
# than torch's 30 minutes.
COLLECTIVE_TIMEOUT_S = 300.0


def collective_timeout() -> timedelta:
    return timedelta(seconds=COLLECTIVE_TIMEOUT_S)


@dataclass(frozen=True)
class Peer:
    rank: int
    host: str
    pid: int


@dataclass
class RankWatch:
    """Watches the other ranks on this host; ``disarm()`` once the run is ending."""

    rank: int
    peers: tuple[Peer, ...]
    _armed: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    _fds: dict[int, Peer] = field(default_factory=dict)  # pidfd -> the rank it watches
    _once: threading.Lock = field(default_factory=threading.Lock)

    def start(self) -> RankWatch:
        """Arm the watch (from the main thread: it installs a SIGTERM handler)."""
        for peer in self.peers:
            with contextlib.suppress(OSError):  # gone already: its collectives fail instead
                self._fds[os.pidfd_open(peer.pid)] = peer
        wake_r, wake_w = os.pipe()
        os.set_blocking(wake_w, False)
        signal.set_wakeup_fd(wake_w)  # written by the C-level handler, whatever the main thread does
        signal.signal(signal.SIGTERM, lambda *_: self._stop())
        sys.stderr = _StderrGuard(sys.stderr, self)
        self._armed.set()
        self._thread = threading.Thread(target=self._watch, args=(wake_r,), name="rank-watch", daemon=True)
        self._thread.start()
        return self

    def disarm(self) -> None:
        self._armed.clear()

    def stop_if_a_rank_died(self, within_s: float) -> None:
        """End this rank with the watch's line if a watched rank exits within ``within_s``
        seconds (a failed collective: its peer's socket closed as it died); else return."""
        if not self._armed.is_set() or not self._fds:
            return
        ready, _, _ = select.select(list(self._fds), [], [], within_s)
        if ready:
            self._stop()

    def dead(self) -> Peer | None:
        """A watched rank that has exited (now: no wait)."""
        ready, _, _ = select.select(list(self._fds), [], [], 0)
        return self._fds[ready[0]] if ready else None

    def _watch(self, wake: int) -> None:
        while True:  # until a rank exits, or SIGTERM (the wakeup fd carries each signal's number)
            ready, _, _ = select.select([*self._fds, wake], [], [])
            if wake not in ready or signal.SIGTERM in os.read(wake, 64):
                break
        self._stop()

    def _stop(self) -> None:
        if not self._armed.is_set():
            if self._thread is not None and threading.current_thread() is self._thread:
                return  # the run is ending: a rank that exits now has finished
            os._exit(1)  # SIGTERM while ending
        with self._once:  # the watch thread, the SIGTERM handler and a stderr write may all come
            peer = self.dead()
            if peer is not None:
                why = (f"rank {peer.rank} (pid {peer.pid} on {peer.host}) exited mid-run (killed, or "
                       f"failed: see its own message); rank {self.rank} stops")
            else:
                why = f"rank {self.rank} stopped by SIGTERM (torchrun stops every rank once one fails)"
            # on a line of its own: a progress bar may be mid-line on stderr (it redraws with \r)
            line = f"\nsketchify train-policy: error: {why}; rerun with --resume to continue from the last checkpoint\n"
            with contextlib.suppress(OSError):
                os.write(2, line.encode())
            os._exit(1)  # the collectives this rank waits in can never complete


class _StderrGuard:
    """``sys.stderr``, whose first write after a watched rank exited is the watch's line."""

    def __init__(self, stream: Any, watch: RankWatch) -> None:
        self._stream, self._watch = stream, watch

    def write(self, text: str) -> int:
        if self._watch._armed.is_set() and self._watch.dead() is not None:
            self._watch._stop()
        return self._stream.write(text)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def watch_ranks(rank: int, world_size: int) -> RankWatch:
    """Gather every rank's (host, pid) (a collective: every rank calls it) and watch the other
    ranks on this host (Linux pidfds; elsewhere only the collective timeout applies)."""
    import torch.distributed as dist

    me = (socket.gethostname(), os.getpid())
    everyone: list[tuple[str, int] | None] = [None] * world_size
    dist.all_gather_object(everyone, me)
    peers = tuple(Peer(r, host, pid) for r, (host, pid) in enumerate(everyone)  # type: ignore[misc]
                  if r != rank and host == me[0])
    watch = RankWatch(rank, peers)
    if not hasattr(os, "pidfd_open") or threading.current_thread() is not threading.main_thread():
        return watch  # unarmed: only the collective timeout applies
    return watch.start()
