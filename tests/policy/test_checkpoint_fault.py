"""A checkpoint is never half-written: training stopped by a full disk while it writes
``policy.safetensors`` leaves the previous one whole and loadable, and ``--resume`` from it ends
with the weights of a run that never stopped.

The disk is a real one, filled for real: a 64 MB tmpfs mounted over the run directory in a
private mount namespace (``unshare --user --map-root-user --mount``: no root needed), so the
write fails with ENOSPC in the kernel, part-way through the file, as on a full volume.
"""

from __future__ import annotations

import importlib
import json
import shutil
import subprocess
import sys

import pytest
import torch

from sketchify.policy import train
from sketchify.policy.checkpoint import load_policy_checkpoint

from .test_train import _small_run

UNSHARE = shutil.which("unshare")

# Run in the namespace: train to step 8 with a checkpoint every 4; once the step-4 checkpoint is
# in place, fill the disk until 1.5 checkpoints' worth is free, so that at step 8 the periodic
# copy still fits and policy.safetensors's own write runs out of space half-way. The run
# directory is then copied out (the tmpfs goes with the namespace).
SCRIPT = r"""
import json, os, shutil, sys
from pathlib import Path
from sketchify.policy import TrainConfig, train
fields = json.loads(sys.argv[1])
cfg = TrainConfig(**{**fields, "shards": tuple(fields["shards"])})
out, keep = Path(cfg.out), Path(sys.argv[2])
def fill(step, _row):
    if step == 4:
        size = (out / "policy.safetensors").stat().st_size
        st = os.statvfs(out)
        with open(out / "filler", "wb") as f:
            f.write(b"\1" * (st.f_bavail * st.f_frsize - size * 3 // 2))
try:
    train(cfg, on_step=fill)
    error = None
except Exception as err:
    error = f"{type(err).__name__}: {err}"
(out / "filler").unlink()
shutil.copytree(out, keep)
print(json.dumps({"error": error}))
"""


def _namespaces_work() -> bool:
    if UNSHARE is None:
        return False
    done = subprocess.run([UNSHARE, "-Urm", "sh", "-c", "mount -t tmpfs -o size=1m tmpfs /mnt"],
                          capture_output=True)
    return done.returncode == 0


@pytest.mark.skipif(not _namespaces_work(), reason="needs unshare and user namespaces (a tmpfs without root)")
def test_a_full_disk_leaves_the_previous_checkpoint_loadable(tmp_path):
    cfg = _small_run(tmp_path, "straight")
    train(cfg)
    run, keep = tmp_path / "run", tmp_path / "kept"
    run.mkdir()
    fields = {"shards": list(cfg.shards), "out": str(run), "image_size": cfg.image_size, "steps": cfg.steps,
              "batch_size": cfg.batch_size, "lr": cfg.lr, "shuffle_buffer": cfg.shuffle_buffer,
              "checkpoint_every": cfg.checkpoint_every}
    mount = f"mount -t tmpfs -o size=64m tmpfs {run} && exec \"$0\" -c \"$1\" \"$2\" \"$3\""
    done = subprocess.run([UNSHARE, "-Urm", "sh", "-c", mount, sys.executable, SCRIPT, json.dumps(fields),
                           str(keep)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    error = json.loads(done.stdout.splitlines()[-1])["error"]
    assert error is not None and "policy.safetensors: cannot write checkpoint" in error, error
    assert "No space left on device" in error and "\n" not in error
    assert not [p.name for p in keep.rglob("*.tmp")]  # the half-written file was removed
    assert (keep / "checkpoints" / "step-000008.safetensors").is_file()  # written before the disk filled
    assert load_policy_checkpoint(keep / "policy.safetensors").step == 4  # the previous one, whole
    train(_small_run(tmp_path, "kept"), resume=True)
    a = load_policy_checkpoint(tmp_path / "straight" / "policy.safetensors").state_dict
    b = load_policy_checkpoint(keep / "policy.safetensors").state_dict
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_a_run_stopped_between_a_checkpoints_files_resumes_from_a_matching_pair(tmp_path, monkeypatch):
    """Killed after ``policy.safetensors`` of step 8 but before ``optimizer.safetensors`` (a
    rank's death ends the others wherever they are): --resume takes step 4's policy from
    checkpoints/, matching the optimizer, and ends with the uninterrupted run's weights."""
    train_module = importlib.import_module("sketchify.policy.train")  # the package's train is the function

    train(_small_run(tmp_path, "straight"))
    save_optimizer = train_module.save_optimizer

    class Killed(Exception):
        pass

    def killed_at_8(path, optimizer, names, step):
        if step == 8:
            raise Killed
        save_optimizer(path, optimizer, names, step)

    monkeypatch.setattr(train_module, "save_optimizer", killed_at_8)
    with pytest.raises(Killed):
        train(_small_run(tmp_path, "cut"))
    monkeypatch.undo()
    assert load_policy_checkpoint(tmp_path / "cut" / "policy.safetensors").step == 8  # ahead of the optimizer
    train(_small_run(tmp_path, "cut", steps=8), resume=True)
    a = load_policy_checkpoint(tmp_path / "straight" / "policy.safetensors").state_dict
    b = load_policy_checkpoint(tmp_path / "cut" / "policy.safetensors").state_dict
    assert all(torch.equal(a[k], b[k]) for k in a)
