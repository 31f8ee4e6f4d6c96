"""Data-parallel training on CPU: ``torchrun --nproc-per-node 2 -m sketchify train-policy`` runs
two gloo ranks, each on its share of the shards, and learns what one process learns."""

import json
import os
import shutil
import subprocess
import sys

import pytest

from sketchify.policy import Policy
from sketchify.policy.checkpoint import load_policy_checkpoint

from .conftest import token_accuracy, write_synthetic_shards

# torch's launcher: on PATH, or beside this interpreter (a venv that is not activated).
TORCHRUN = shutil.which("torchrun") or shutil.which("torchrun", path=os.path.dirname(sys.executable))


@pytest.mark.skipif(TORCHRUN is None, reason="torchrun is not installed")
def test_two_cpu_ranks_train_one_policy(tmp_path):
    shards = write_synthetic_shards(tmp_path / "shards", episodes=4, per_shard=1, size=32)
    out = tmp_path / "run"
    cmd = [TORCHRUN, "--standalone", "--nproc-per-node", "2", "-m", "sketchify", "train-policy",
           "--shards", str(shards), "--out", str(out), "--preset", "tiny", "--image-size", "32",
           "--steps", "200", "--batch-size", "4", "--lr", "3e-3", "--shuffle-buffer", "64",
           "--checkpoint-every", "1000", "--precision", "fp32"]  # fp32: the same score on every CPU
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.count("trained to step 200") == 1  # rank 0 reports, rank 1 stays quiet
    header = json.loads((out / "metrics.jsonl").read_text().splitlines()[0])
    assert header["world_size"] == 2
    assert load_policy_checkpoint(out / "policy.safetensors").step == 200
    # Two ranks of 4 windows: a global batch of 8 over all four episodes, which it fits.
    assert token_accuracy(Policy.load(out / "policy.safetensors"), shards) > 0.8  # chance: 1/256 a token
