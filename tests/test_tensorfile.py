"""Checkpoint bytes are a function of tensors and metadata alone (safetensors orders its
metadata map differently in every process)."""

import subprocess
import sys

import torch
from safetensors.torch import load

from sketchify.tensorfile import canonical, safetensors_bytes

_SAVE = """
import sys, torch
from sketchify.tensorfile import safetensors_bytes
meta = {k: str(i) for i, k in enumerate(["step", "format", "policy_config", "kind", "train", "z", "a"])}
sys.stdout.buffer.write(safetensors_bytes({"w": torch.arange(6.0), "b": torch.ones(2, dtype=torch.int64)}, meta))
"""


def test_the_same_checkpoint_has_the_same_bytes_in_every_process():
    outputs = {subprocess.run([sys.executable, "-c", _SAVE], capture_output=True, check=True).stdout
               for _ in range(4)}
    assert len(outputs) == 1
    data = outputs.pop()
    assert int.from_bytes(data[:8], "little") % 8 == 0
    tensors = load(data)
    assert torch.equal(tensors["w"], torch.arange(6.0)) and tensors["b"].tolist() == [1, 1]


def test_canonical_keeps_tensors_and_metadata(tmp_path):
    from safetensors import safe_open

    data = safetensors_bytes({"x": torch.eye(3)}, {"b": "2", "a": "1"})
    assert canonical(data) == data  # already canonical: a fixed point
    path = tmp_path / "t.safetensors"
    path.write_bytes(data)
    with safe_open(str(path), "pt") as f:
        assert f.metadata() == {"a": "1", "b": "2"}
        assert torch.equal(f.get_tensor("x"), torch.eye(3))
