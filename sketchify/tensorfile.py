"""safetensors bytes that are the same for the same tensors and metadata.

The safetensors library writes its header's ``__metadata__`` map in hash order, which differs
from process to process, so a checkpoint saved twice from the same weights had different bytes.
Every checkpoint sketchify writes goes through ``safetensors_bytes``: the header's JSON with
sorted keys, space-padded to 8 bytes (the library's alignment); the data block is left as is.
"""

from __future__ import annotations

import json
from collections.abc import Mapping

import torch


def canonical(data: bytes) -> bytes:
    """``data`` (a safetensors file) with its header in one fixed order."""
    n = int.from_bytes(data[:8], "little")
    header = json.loads(data[8 : 8 + n])
    text = json.dumps(header, sort_keys=True, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    return len(text).to_bytes(8, "little") + text + data[8 + n :]


def safetensors_bytes(tensors: Mapping[str, torch.Tensor], metadata: Mapping[str, str] | None = None) -> bytes:
    """``safetensors.torch.save`` with a canonical header."""
    from safetensors.torch import save

    return canonical(save(dict(tensors), metadata=dict(metadata) if metadata is not None else None))
