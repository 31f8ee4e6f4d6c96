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

``disarm`` is called between the two barriers of the run's end: once every rank has reached
the first, one that exits is finishing, not failing. ``--resume`` continues from the last
checkpoint (docs/design.md, "Faults").
"""

from __future__ import annotations

import contextlib
import os
import select
import socket
import threading
from dataclasses import dataclass, field
from datetime import timedelta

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

    def start(self) -> RankWatch:
        fds = {}
        for peer in self.peers:
            with contextlib.suppress(OSError):  # gone already: its collectives fail instead
                fds[os.pidfd_open(peer.pid)] = peer
        if fds:
            self._armed.set()
            self._thread = threading.Thread(target=self._watch, args=(fds,), name="rank-watch",
                                            daemon=True)
            self._thread.start()
        return self

    def disarm(self) -> None:
        self._armed.clear()

    def _watch(self, fds: dict[int, Peer]) -> None:
        ready, _, _ = select.select(list(fds), [], [])  # readable once that process has exited
        if not self._armed.is_set():
            return
        peer = fds[ready[0]]
        # on a line of its own: a progress bar may be mid-line on stderr (it redraws with \r)
        line = (f"\nsketchify train-policy: error: rank {peer.rank} (pid {peer.pid} on {peer.host}) "
                f"exited mid-run (killed, or failed: see its own message); rank {self.rank} stops; "
                "rerun with --resume to continue from the last checkpoint\n")
        with contextlib.suppress(OSError):
            os.write(2, line.encode())
        os._exit(1)  # the collectives this rank waits in can never complete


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
    return watch.start() if hasattr(os, "pidfd_open") else watch
