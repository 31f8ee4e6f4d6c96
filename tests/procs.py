"""Processes seen through /proc, for the tests that kill a command's workers mid-run."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from pathlib import Path


def cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def _children() -> dict[int, list[int]]:
    out: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    return out


def descendants(pid: int) -> list[int]:
    children, out, todo = _children(), [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


def holding(pids: list[int], path: Path) -> list[int]:
    """Those of ``pids`` with ``path`` open (their /proc/PID/fd links)."""
    want, out = os.path.realpath(path), []
    for pid in pids:
        try:
            fds = list(Path(f"/proc/{pid}/fd").iterdir())
        except OSError:
            continue
        for fd in fds:
            try:
                if os.readlink(fd) == want:
                    out.append(pid)
                    break
            except OSError:
                continue
    return out


def stop_a_writer(pids: list[int], attempts: list[Path]) -> tuple[Path, list[int]] | None:
    """SIGSTOP those of ``pids`` that hold one of ``attempts`` (a part's attempt files) open, when
    that file is still there afterwards (its part is then unfinished, and stays so): (the file,
    the pids stopped), or None (and none left stopped)."""
    for path in attempts:
        if writers := holding(pids, path):
            for pid in writers:
                os.kill(pid, signal.SIGSTOP)
            if path.exists():
                return path, writers
            for pid in writers:  # it ended between the look and the stop
                os.kill(pid, signal.SIGCONT)
    return None


class BlockedBag:
    """A ROS 2 bag directory whose storage files are FIFOs until ``unblock()``: a worker that
    reads it waits in open(), holding its part's attempt file open, for as long as the test
    likes, so that a kill lands mid-part whatever the machine's speed or load (a long bag read
    while the test watched was sometimes done before the watcher ran). The main process never
    opens a bag directory's storage files (it plans from metadata.yaml and fingerprints only
    regular files), so nothing else blocks."""

    def __init__(self, bag: Path, keep: Path):
        self.bag, self.keep = bag, keep
        keep.mkdir(parents=True, exist_ok=False)
        for f in sorted(bag.iterdir()):
            if f.name != "metadata.yaml":
                os.replace(f, keep / f.name)  # a rename keeps the bytes and the mtime
                os.mkfifo(f)

    def unblock(self) -> None:
        """The real files back in place (a process still waiting on a FIFO waits on: kill it
        first)."""
        for f in sorted(self.keep.iterdir()):
            os.unlink(self.bag / f.name)
            os.replace(f, self.bag / f.name)


def pool_workers(pid: int) -> list[int]:
    """The workers of ``pid``'s forkserver pool (the resource tracker is another child)."""
    servers = [p for p in descendants(pid) if b"forkserver" in cmdline(p)]
    return [w for p in servers for w in descendants(p)]


def kill_all(pids: list[int]) -> None:
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def spawned_workers(pid: int) -> list[int]:
    """The multiprocessing spawn children of ``pid`` (not its resource tracker)."""
    return [c for c in _children().get(pid, []) if b"spawn_main" in cmdline(c)]


def kill_a_spawned_worker(proc: subprocess.Popen, timeout_s: float = 60) -> str:
    """SIGKILL ``proc``'s first spawned worker as soon as one runs; ``proc``'s stderr once it
    ends (it is killed if it is still running ``timeout_s`` later: a hang fails the test)."""
    try:
        deadline = time.monotonic() + 120
        while not (workers := spawned_workers(proc.pid)) and proc.poll() is None:
            assert time.monotonic() < deadline
            time.sleep(0.01)
        assert workers, "the run ended before a worker started"
        os.kill(workers[0], signal.SIGKILL)
        return proc.communicate(timeout=timeout_s)[1]
    finally:
        proc.kill()
