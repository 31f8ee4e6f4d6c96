"""Policy checkpoints in safetensors (docs/design.md, "Checkpoints").

``policy.safetensors``: the network's fp32 weights and buffers; the metadata holds JSON of the
architecture (``policy_config``), the action tokenizer's statistics, the training config and the
step, so the file alone rebuilds the policy. ``optimizer.safetensors``: AdamW's moments per
parameter (named, checked on load) and the param groups, for ``--resume``.

Never half-written: each file is written under a temporary name, fsynced and renamed
(``atomic_write_bytes``), so a full disk or a kill leaves the previous file whole and loadable.
A checkpoint is three files, written in this order: ``checkpoints/step-N``, ``policy``,
``optimizer``. A run stopped between them (a rank's death ends the others at any point) leaves
a policy one checkpoint ahead of the optimizer; ``resume_checkpoint`` then takes the policy of
the optimizer's step from ``checkpoints/``, so ``--resume`` always starts from a matching pair.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from sketchify.atomic import atomic_write_bytes
from sketchify.policy.action_tokenizer import ActionTokenizer
from sketchify.policy.config import PolicyConfig
from sketchify.policy.errors import PolicyError

FORMAT = "sketchify-policy"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class PolicyCheckpoint:
    policy_config: PolicyConfig
    action_tokenizer: ActionTokenizer
    train_config: dict[str, Any]
    step: int
    state_dict: dict[str, torch.Tensor]
    # What the shards it trained on looked like (``frame_size`` [H, W] of their frames, ...), so
    # eval renders what the policy was trained on; {} for checkpoints written before it existed.
    data: dict[str, Any] = dataclasses.field(default_factory=dict)


def _write(path: Path, tensors: dict[str, torch.Tensor], metadata: dict[str, str]) -> None:
    from sketchify.tensorfile import safetensors_bytes

    tensors = {k: v.detach().to("cpu").contiguous() for k, v in tensors.items()}
    try:
        atomic_write_bytes(path, safetensors_bytes(tensors, metadata))
    except OSError as err:
        raise PolicyError(f"{path}: cannot write checkpoint: {err}") from err


def _read(path: Path) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    from safetensors import SafetensorError
    from safetensors.torch import load

    try:
        data = Path(path).read_bytes()
        tensors = load(data)
    except FileNotFoundError:
        raise PolicyError(f"{path}: no such checkpoint") from None
    except (OSError, SafetensorError, ValueError) as err:
        raise PolicyError(f"{path}: not a readable safetensors file: {err}") from err
    return tensors, _metadata(path, data)


def _metadata(path: Path, data: bytes) -> dict[str, str]:
    # The safetensors header: 8-byte little-endian length, then JSON with "__metadata__".
    try:
        n = int.from_bytes(data[:8], "little")
        return json.loads(data[8 : 8 + n]).get("__metadata__") or {}
    except (ValueError, UnicodeDecodeError) as err:
        raise PolicyError(f"{path}: bad safetensors header: {err}") from err


def save_policy(path: str | Path, network: nn.Module, policy_config: PolicyConfig,
                action_tokenizer: ActionTokenizer, train_config: dict[str, Any], step: int,
                data: dict[str, Any] | None = None) -> None:
    metadata = {
        "format": FORMAT,
        "format_version": str(FORMAT_VERSION),
        "policy_config": json.dumps(policy_config.to_dict(), sort_keys=True),
        "action_tokenizer": json.dumps(action_tokenizer.to_dict(), sort_keys=True),
        "train_config": json.dumps(train_config, sort_keys=True),
        "step": str(step),
        "data": json.dumps(data or {}, sort_keys=True),
    }
    state = {k: v.float() if v.is_floating_point() else v for k, v in network.state_dict().items()}
    _write(Path(path), state, metadata)


def load_policy_checkpoint(path: str | Path) -> PolicyCheckpoint:
    tensors, meta = _read(Path(path))
    if meta.get("format") != FORMAT:
        raise PolicyError(f"{path}: not a sketchify policy checkpoint (format {meta.get('format')!r})")
    try:
        return PolicyCheckpoint(
            policy_config=PolicyConfig.from_dict(json.loads(meta["policy_config"])),
            action_tokenizer=ActionTokenizer.from_dict(json.loads(meta["action_tokenizer"])),
            train_config=json.loads(meta.get("train_config", "{}")),
            step=int(meta.get("step", "0")),
            state_dict=tensors,
            data=json.loads(meta.get("data", "{}")),
        )
    except (KeyError, ValueError, TypeError) as err:
        raise PolicyError(f"{path}: bad checkpoint metadata: {err}") from err
    except PolicyError as err:
        raise PolicyError(f"{path}: {err}") from err


def resume_checkpoint(out: Path, policy_file: str, optimizer_file: str) -> PolicyCheckpoint:
    """The policy to resume ``out``'s run from: the one of the step ``optimizer_file`` was saved
    at (``policy_file``, else that step's copy in ``checkpoints/``; the module docstring)."""
    policy = load_policy_checkpoint(out / policy_file)
    step = _optimizer_step(out / optimizer_file)
    if step == policy.step:
        return policy
    copy = out / "checkpoints" / f"step-{step:06d}.safetensors"
    if not copy.is_file():
        raise PolicyError(f"{out}: {optimizer_file} is from step {step}, {policy_file} from {policy.step}, "
                          f"and {copy.name} is gone; no matching pair to resume from")
    return load_policy_checkpoint(copy)


def _optimizer_step(path: Path) -> int:
    """The step in an optimizer file's metadata (its header only: the moments are not read)."""
    try:
        with open(path, "rb") as f:
            n = int.from_bytes(f.read(8), "little")
            meta = json.loads(f.read(n)).get("__metadata__") or {}
        return int(meta["step"])
    except FileNotFoundError:
        raise PolicyError(f"{path}: no such checkpoint (the run stopped before its first checkpoint "
                          "was complete: start it again without --resume)") from None
    except (OSError, ValueError, KeyError, UnicodeDecodeError) as err:
        raise PolicyError(f"{path}: bad optimizer checkpoint: {err}") from err


def load_weights(path: str | Path, network: nn.Module, state_dict: dict[str, torch.Tensor]) -> None:
    try:
        network.load_state_dict(state_dict, strict=True)
    except RuntimeError as err:
        first = str(err).splitlines()[0:2]
        raise PolicyError(f"{path}: weights do not fit the network: {' '.join(first)}") from err


def save_optimizer(path: str | Path, optimizer: torch.optim.Optimizer,
                   names: list[str], step: int) -> None:
    """AdamW state as ``<param name>/<key>`` tensors; the param groups (without params) as JSON."""
    sd = optimizer.state_dict()
    tensors = {}
    for index, state in sd["state"].items():
        for key, value in state.items():
            tensors[f"{names[index]}/{key}"] = value if torch.is_tensor(value) else torch.tensor(value)
    groups = [{k: v for k, v in g.items() if k != "params"} for g in sd["param_groups"]]
    metadata = {"format": FORMAT + "-optimizer", "param_groups": json.dumps(groups),
                "param_names": json.dumps(names), "step": str(step)}
    _write(Path(path), tensors, metadata)


def load_optimizer(path: str | Path, optimizer: torch.optim.Optimizer, names: list[str]) -> int:
    """Restore ``optimizer`` from ``path``; returns the step it was saved at."""
    tensors, meta = _read(Path(path))
    try:
        stored_names = json.loads(meta["param_names"])
        groups = json.loads(meta["param_groups"])
        step = int(meta["step"])
    except (KeyError, ValueError) as err:
        raise PolicyError(f"{path}: bad optimizer metadata: {err}") from err
    if stored_names != names:
        raise PolicyError(f"{path}: optimizer state is for other parameters than this network")
    index = {name: i for i, name in enumerate(names)}
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in tensors.items():
        name, _, field = key.rpartition("/")
        state.setdefault(index[name], {})[field] = value
    # Each moment in its parameter's memory layout (channels-last conv kernels): as the
    # uninterrupted run made it (zeros_like), so that a kernel that walks raw memory (fused
    # AdamW) meets the same layout after a resume.
    params = [p for group in optimizer.param_groups for p in group["params"]]
    for i, fields in state.items():
        for field, value in fields.items():
            if value.shape == params[i].shape:
                fields[field] = torch.empty_like(params[i], dtype=value.dtype).copy_(value)
    sd = optimizer.state_dict()
    for group, stored in zip(sd["param_groups"], groups, strict=True):
        group.update(stored)
    optimizer.load_state_dict({"state": state, "param_groups": sd["param_groups"]})
    return step
