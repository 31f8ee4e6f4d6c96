"""A rank of ``torchrun --nproc-per-node 2 ... train-policy`` killed mid-run: the run ends within
60 s with one line naming the rank, and ``--resume`` then ends with the weights of a run that
was never interrupted, bit for bit (same CPU, same thread count)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from procs import descendants

from sketchify.policy.checkpoint import load_policy_checkpoint

from .conftest import write_synthetic_shards

TORCHRUN = shutil.which("torchrun") or shutil.which("torchrun", path=os.path.dirname(sys.executable))
STEPS, EVERY = 12, 4


def _cmd(shards: Path, out: Path, *extra: str) -> list[str]:
    return [TORCHRUN, "--standalone", "--nproc-per-node", "2", "-m", "sketchify", "train-policy",
            "--shards", str(shards), "--out", str(out), "--preset", "tiny", "--image-size", "32",
            "--steps", str(STEPS), "--batch-size", "2", "--lr", "3e-3", "--shuffle-buffer", "16",
            "--checkpoint-every", str(EVERY), *extra]


ENV = {**os.environ, "OMP_NUM_THREADS": "1"}
# (a run takes ~20 s on a quiet 2-core machine; 600 s: one shared by a dozen jobs took ~250 s)


def _rank_pid(torchrun: subprocess.Popen, rank: int) -> int | None:
    for pid in descendants(torchrun.pid):
        try:
            env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if f"RANK={rank}".encode() in env and b"-m\0sketchify" in Path(f"/proc/{pid}/cmdline").read_bytes():
            return pid
    return None


def _ours(stderr: str) -> list[str]:
    """sketchify's own lines (torchrun adds its report of the failed ranks)."""
    return [line for line in stderr.splitlines() if line.startswith("sketchify train-policy:")]


def _weights(out: Path) -> dict[str, torch.Tensor]:
    ckpt = load_policy_checkpoint(out / "policy.safetensors")
    assert ckpt.step == STEPS
    return ckpt.state_dict


@pytest.mark.slow
@pytest.mark.skipif(TORCHRUN is None, reason="torchrun is not installed")
@pytest.mark.skipif(not hasattr(os, "pidfd_open"), reason="the rank watch needs Linux pidfds")
def test_a_killed_rank_ends_the_run_then_resume_gives_the_same_weights(tmp_path):
    shards = write_synthetic_shards(tmp_path / "shards", episodes=4, per_shard=1, size=32)
    straight = subprocess.run(_cmd(shards, tmp_path / "straight"), capture_output=True, text=True,
                              timeout=600, env=ENV)
    assert straight.returncode == 0, straight.stderr[-2000:]

    out = tmp_path / "run"
    proc = subprocess.Popen(_cmd(shards, out), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=ENV)
    try:
        # kill rank 1 once the first checkpoint is in place, so --resume has one to start from
        first = out / "optimizer.safetensors"  # the last of a checkpoint's files
        deadline = time.monotonic() + 240
        while not first.exists() and proc.poll() is None:
            assert time.monotonic() < deadline, "no checkpoint was written"
            time.sleep(0.01)
        victim = _rank_pid(proc, 1)
        assert victim is not None and proc.poll() is None, "the run ended before the kill"
        os.kill(victim, signal.SIGKILL)
        killed = time.monotonic()
        _, err = proc.communicate(timeout=60)
        took = time.monotonic() - killed
    finally:
        proc.kill()
    assert proc.returncode == 1 and took < 60, (took, err[-2000:])
    assert load_policy_checkpoint(out / "policy.safetensors").step < STEPS, "the kill came after the end"
    ours = _ours(err)
    assert len(ours) == 1 and f"rank 1 (pid {victim} " in ours[0] and "--resume" in ours[0], (victim, ours, err[-1000:])

    resumed = subprocess.run(_cmd(shards, out, "--resume"), capture_output=True, text=True,
                             timeout=600, env=ENV)
    assert resumed.returncode == 0, _ours(resumed.stderr) or resumed.stderr[-2000:]
    a, b = _weights(tmp_path / "straight"), _weights(out)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
