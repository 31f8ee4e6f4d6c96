"""Translator checkpoints: ours (safetensors) and the legacy PyTorch layouts we import.

Ours is one ``.safetensors`` file: the generator's ``state_dict`` under pix2pix's own keys
(``model.1.weight`` ...), optional extra tensors under keys holding a ``/`` (a trainer's optimizer
state, ``optim_G/...``; never generator keys), and string metadata:

- ``kind``: ``"translator"``; ``format``: ``"1"``
- ``generator``: JSON of ``GeneratorConfig`` (arch, ngf, norm, input_nc, output_nc, use_dropout)
- ``preprocess``: JSON of ``PreprocessConfig`` (load_size, resize)
- ``training``: JSON object, free form (step, data, losses, where the weights came from ...)

Legacy files, read with ``torch.load(weights_only=True)`` only:

- PhotoSketch ``latest_net_G.pth``: resnet_9blocks, batch norm, 3 -> 1; its ResNet blocks keep a
  ``Dropout(0)`` module, so their keys are ``conv_block.1/.2/.6/.7`` (upstream: ``.1/.2/.5/.6``).
- pytorch-CycleGAN-and-pix2pix generators: ResNet or U-Net, any norm, maybe wrapped by
  DataParallel (``module.`` prefix), with or without ``num_batches_tracked``.

The architecture is inferred from keys and shapes when not given, then the file must match the
built module key for key and shape for shape; otherwise the error names the first bad key.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from sketchify.io import typed_line
from sketchify.translate.configs import (  # torch-free; PreprocessConfig re-exported
    PreprocessConfig,
    TranslatorConfig,
    is_safetensors,
    parse_header,
    translator_config,
)
from sketchify.translate.digest import file_sha256  # torch-free; re-exported
from sketchify.translate.errors import TranslatorError
from sketchify.translate.generators import (
    GENERATORS,
    GeneratorConfig,
)
from sketchify.translate.layouts import (
    _is_norm_stat,
    _normalize_keys,
    _to_dropout_layout,
    infer_generator_config,
)

FORMAT_VERSION = "1"


@dataclass(frozen=True)
class TranslatorCheckpoint:
    """A loaded checkpoint: the generator's weights under upstream keys, and what describes them."""

    path: str
    sha256: str
    generator: GeneratorConfig
    preprocess: PreprocessConfig
    training: dict[str, Any]
    state_dict: dict[str, torch.Tensor]
    extra: dict[str, torch.Tensor] = field(default_factory=dict)
    source_format: str = "sketchify"  # "sketchify" | "photosketch" | "pix2pix"

    def config(self) -> TranslatorConfig:
        return translator_config(self.generator, self.preprocess, self.training)

    def build(self, copy: bool = True) -> nn.Module:
        """The generator module with these weights (training layout: real BatchNorm2d).

        ``copy=False`` shares the tensors with this checkpoint (for read-only use).
        """
        net = skeleton(self.generator)
        state = {k: v.clone() for k, v in self.state_dict.items()} if copy else self.state_dict
        net.load_state_dict(state, strict=True, assign=True)
        return net


def skeleton(config: GeneratorConfig) -> nn.Module:
    """The generator's module tree on the meta device: keys and shapes, no memory, no init."""
    with torch.device("meta"):
        return GENERATORS[config.arch](config)


# ---------------------------------------------------------------------------- saving


def save_translator(
    path: str | Path,
    generator: nn.Module | Mapping[str, torch.Tensor],
    config: GeneratorConfig,
    *,
    preprocess: PreprocessConfig | None = None,
    training: Mapping[str, Any] | None = None,
    extra: Mapping[str, torch.Tensor] | None = None,
) -> Path:
    """Write our checkpoint atomically (temp name + fsync + rename); returns the path."""
    from sketchify.tensorfile import safetensors_bytes

    path = Path(path)
    state = generator.state_dict() if isinstance(generator, nn.Module) else dict(generator)
    _check_against(skeleton(config), _fill_batches_tracked(state, config), path, config)
    tensors = {k: v.detach().to("cpu").contiguous().clone() for k, v in state.items()}
    for key, value in (extra or {}).items():
        if "/" not in key:
            raise TranslatorError(f"{path}: extra tensor key {key!r} must contain '/'")
        tensors[key] = value.detach().to("cpu").contiguous().clone()
    metadata = {
        "kind": "translator",
        "format": FORMAT_VERSION,
        "generator": json.dumps(config.to_dict(), sort_keys=True),
        "preprocess": json.dumps(asdict(preprocess or PreprocessConfig()), sort_keys=True),
        "training": json.dumps(dict(training or {}), sort_keys=True),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        with open(tmp, "wb") as fh:
            fh.write(safetensors_bytes(tensors, metadata))
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def export_translator(
    src: str | Path, out: str | Path, config: GeneratorConfig | None = None
) -> Path:
    """Convert any checkpoint we can load (legacy ``.pth`` included) to ours."""
    ckpt = load_translator(src, config)
    training = dict(ckpt.training)
    if ckpt.source_format != "sketchify":
        training.setdefault(
            "imported_from",
            {"file": Path(src).name, "format": ckpt.source_format, "sha256": ckpt.sha256},
        )
    return save_translator(
        out, ckpt.state_dict, ckpt.generator, preprocess=ckpt.preprocess, training=training
    )


# ---------------------------------------------------------------------------- loading


def load_translator(
    path: str | Path, config: GeneratorConfig | None = None
) -> TranslatorCheckpoint:
    """Load ours or a legacy generator file; ``config`` overrides architecture inference."""
    path = Path(path)
    if not path.is_file():
        raise TranslatorError(f"{path}: no such checkpoint file")
    sha = file_sha256(path)
    if is_safetensors(path):
        return _load_safetensors(path, sha, config)
    state = _torch_load(path)
    return _from_state_dict(path, sha, state, config, PreprocessConfig(), {}, {})


def _load_safetensors(path: Path, sha: str, config: GeneratorConfig | None) -> TranslatorCheckpoint:
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt", device="cpu") as fh:
            metadata = fh.metadata() or {}
            tensors = {key: fh.get_tensor(key) for key in fh.keys()}  # noqa: SIM118 (not a dict)
    except Exception as err:  # SafetensorError, OSError: corrupt or truncated
        raise TranslatorError(
            f"{path}: not a readable safetensors file ({typed_line(err)})"
        ) from err
    extra = {k: v for k, v in tensors.items() if "/" in k}
    state = {k: v for k, v in tensors.items() if "/" not in k}
    if not metadata.get("kind"):
        # bare weights someone converted themselves: treat like a legacy state dict
        return _from_state_dict(path, sha, state, config, PreprocessConfig(), {}, extra)
    if metadata["kind"] != "translator":
        raise TranslatorError(f"{path}: a {metadata['kind']!r} checkpoint, not a translator")
    try:
        stored, preprocess, training = parse_header(metadata)
    except (KeyError, ValueError, TypeError) as err:
        raise TranslatorError(f"{path}: bad translator metadata ({typed_line(err)})") from err
    except TranslatorError as err:
        raise TranslatorError(f"{path}: bad translator metadata ({err})") from err
    return _from_state_dict(path, sha, state, config or stored, preprocess, training, extra, True)


def _torch_load(path: Path) -> dict[str, torch.Tensor]:
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # UnpicklingError, RuntimeError, EOFError, zip errors ...
        reason = _load_failure(err)
        raise TranslatorError(f"{path}: not a readable PyTorch checkpoint ({reason})") from err
    if isinstance(obj, Mapping) and "state_dict" in obj and isinstance(obj["state_dict"], Mapping):
        obj = obj["state_dict"]
    if not isinstance(obj, Mapping) or not obj:
        raise TranslatorError(f"{path}: holds a {type(obj).__name__}, not a generator state_dict")
    for key, value in obj.items():
        if not isinstance(value, torch.Tensor):
            raise TranslatorError(
                f"{path}: entry {key!r} is a {type(value).__name__}, not a tensor"
            )
    return dict(obj)


def _load_failure(err: BaseException) -> str:
    """The useful part of a torch.load failure, on one line."""
    full = str(err)
    marker = "WeightsUnpickler error:"
    if marker in full:
        detail = full.split(marker, 1)[1].strip().splitlines()[0]
        if "global" in detail.lower():
            return "holds Python objects besides tensors; refusing to unpickle them"
        return detail.split(". ")[0].strip()
    return typed_line(err).split(". ")[0]


# ---------------------------------------------------------------------------- layouts


def _from_state_dict(
    path: Path,
    sha: str,
    state: dict[str, torch.Tensor],
    config: GeneratorConfig | None,
    preprocess: PreprocessConfig,
    training: dict[str, Any],
    extra: dict[str, torch.Tensor],
    ours: bool = False,
) -> TranslatorCheckpoint:
    state, source = _normalize_keys(state)
    if config is None:
        config = infer_generator_config(state, path)
    if config.norm == "instance":
        # old PyTorch saved running stats for InstanceNorm; pix2pix drops them on load too
        state = {k: v for k, v in state.items() if not _is_norm_stat(k)}
    state = _to_dropout_layout(state) if config.use_dropout else state
    state = _fill_batches_tracked(state, config)
    _check_against(skeleton(config), state, path, config)
    return TranslatorCheckpoint(
        path=str(path),
        sha256=sha,
        generator=config,
        preprocess=preprocess,
        training=training,
        state_dict=state,
        extra=extra,
        source_format="sketchify" if ours else source,
    )


def _fill_batches_tracked(state: Mapping[str, torch.Tensor], config: GeneratorConfig) -> dict:
    """Files from PyTorch < 0.4.1 have no ``num_batches_tracked``; it never affects outputs."""
    state = dict(state)
    if config.norm != "batch":
        return state
    for key in list(state):
        if key.endswith(".running_mean"):
            counter = key[: -len("running_mean")] + "num_batches_tracked"
            state.setdefault(counter, torch.tensor(0, dtype=torch.long))
    return state


def _check_against(
    net: nn.Module, state: Mapping[str, torch.Tensor], path: str | Path, config: GeneratorConfig
) -> None:
    """Key for key and shape for shape, naming the first missing, unexpected or misshapen key."""
    expected = net.state_dict()
    what = f"{config.arch} (ngf {config.ngf}, norm {config.norm}, {config.input_nc}->{config.output_nc})"
    for key, ref in expected.items():
        if key not in state:
            raise TranslatorError(f"{path}: does not fit {what}: missing key {key!r}")
        got = state[key]
        if tuple(got.shape) != tuple(ref.shape):
            raise TranslatorError(
                f"{path}: does not fit {what}: key {key!r} has shape {tuple(got.shape)}, "
                f"expected {tuple(ref.shape)}"
            )
        if got.is_floating_point() != ref.is_floating_point():
            raise TranslatorError(
                f"{path}: key {key!r} has dtype {got.dtype}, expected {ref.dtype}"
            )
    for key in state:
        if key not in expected:
            raise TranslatorError(f"{path}: does not fit {what}: unexpected key {key!r}")


__all__ = [
    "GENERATORS",
    "PreprocessConfig",
    "TranslatorCheckpoint",
    "export_translator",
    "file_sha256",
    "infer_generator_config",
    "load_translator",
    "save_translator",
]
