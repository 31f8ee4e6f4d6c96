"""Generator checkpoints' key layouts and architecture inference, torch-free.

Shared by ``checkpoints.py`` (torch tensors) and the torch-free engine (``engine.py``, numpy
arrays): only keys and ``.shape`` are looked at. pix2pix saves ``model.N...`` keys (``module.``
under DataParallel); PhotoSketch's ResNet blocks carry a Dropout, moving their second conv and
norm from ``.5/.6`` to ``.6/.7``; U-Nets nest ``model.model.1.model.3...``.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from sketchify.translate.configs import RESNET_BLOCKS, UNET_DOWNS, GeneratorConfig
from sketchify.translate.errors import TranslatorError

_BLOCK_KEY = re.compile(r"^model\.(\d+)\.conv_block\.(\d+)\.(.+)$")


def _normalize_keys(state: dict[str, Any]) -> tuple[dict[str, Any], str]:
    """Strip ``module.``; move Dropout-layout ResNet block keys (.6/.7) to upstream's (.5/.6)."""
    if state and all(k.startswith("module.") for k in state):
        state = {k[len("module.") :]: v for k, v in state.items()}
    second_conv = {
        int(m.group(2)) for k, v in state.items() if (m := _BLOCK_KEY.match(k)) and len(v.shape) == 4
    }
    source = "pix2pix"
    if 6 in second_conv and 5 not in second_conv:
        state = _shift_blocks(state, (6, 7), -1)
        source = "photosketch"
    return state, source


def _to_dropout_layout(state: dict[str, Any]) -> dict[str, Any]:
    """Upstream no-dropout block keys -> the use_dropout=True module's (.5/.6 -> .6/.7)."""
    return _shift_blocks(state, (5, 6), +1)


def _shift_blocks(state: dict[str, Any], layers: tuple[int, ...], by: int) -> dict[str, Any]:
    """ResNet block keys ``model.N.conv_block.L.*`` with L in ``layers`` moved to L + by."""
    out = {}
    for key, value in state.items():
        m = _BLOCK_KEY.match(key)
        if m and int(m.group(2)) in layers:
            key = f"model.{m.group(1)}.conv_block.{int(m.group(2)) + by}.{m.group(3)}"
        out[key] = value
    return out


NORM_STATS = ("running_mean", "running_var", "num_batches_tracked")
"""BatchNorm's buffers: in a state dict, never used by train-mode inference."""


def _is_norm_stat(key: str) -> bool:
    return key.endswith(tuple("." + stat for stat in NORM_STATS))


def infer_generator_config(state: Mapping[str, Any], path: str | Path) -> GeneratorConfig:
    """Architecture from keys and shapes: ResNet block count or U-Net depth, ngf, norm, channels."""
    if "model.model.0.weight" in state:
        return _infer_unet(state, path)
    if "model.1.weight" in state:
        return _infer_resnet(state, path)
    first = next(iter(state), "<none>")
    raise TranslatorError(
        f"{path}: not a pix2pix ResNet or U-Net generator (first key {first!r}; "
        "expected 'model.1.weight' or 'model.model.0.weight')"
    )


def _norm_from(state: Mapping[str, Any], conv_prefix: str, norm_prefix: str) -> str:
    if f"{conv_prefix}.bias" in state:
        return "instance"  # pix2pix gives convs a bias only before InstanceNorm
    if f"{norm_prefix}.running_mean" in state or f"{norm_prefix}.weight" in state:
        return "batch"
    return "none"


def _infer_resnet(state: Mapping[str, Any], path: str | Path) -> GeneratorConfig:
    blocks = {int(m.group(1)) for k in state if (m := _BLOCK_KEY.match(k))}
    by_count = {n: arch for arch, n in RESNET_BLOCKS.items()}
    if len(blocks) not in by_count:
        raise TranslatorError(
            f"{path}: a ResNet generator with {len(blocks)} blocks; sketchify builds "
            + " and ".join(f"{n} ({a})" for n, a in sorted(by_count.items()))
        )
    first = state["model.1.weight"]  # (ngf, input_nc, 7, 7)
    last = max(
        (int(k.split(".")[1]) for k in state if re.match(r"^model\.\d+\.weight$", k)), default=1
    )
    if len(first.shape) != 4:
        raise TranslatorError(
            f"{path}: 'model.1.weight' has shape {tuple(first.shape)}, not a conv"
        )
    return GeneratorConfig(
        arch=by_count[len(blocks)],
        ngf=int(first.shape[0]),
        norm=_norm_from(state, "model.1", "model.2"),
        input_nc=int(first.shape[1]),
        output_nc=int(state[f"model.{last}.weight"].shape[0]),
        use_dropout=False,
    )


def _infer_unet(state: Mapping[str, Any], path: str | Path) -> GeneratorConfig:
    prefix, depth = "model.model.1", 2
    while any(k.startswith(f"{prefix}.model.3.model.") for k in state):
        prefix, depth = f"{prefix}.model.3", depth + 1
    by_depth = {n: arch for arch, n in UNET_DOWNS.items()}
    if depth not in by_depth:
        raise TranslatorError(
            f"{path}: a U-Net generator with {depth} downsamplings; sketchify builds "
            + " and ".join(f"{n} ({a})" for n, a in sorted(by_depth.items()))
        )
    first = state["model.model.0.weight"]  # (ngf, input_nc, 4, 4)
    up = state.get("model.model.3.weight")  # ConvTranspose2d: (2 * ngf, output_nc, 4, 4)
    if len(first.shape) != 4 or up is None or len(up.shape) != 4:
        raise TranslatorError(
            f"{path}: U-Net keys without the outer convs 'model.model.0/3.weight'"
        )
    return GeneratorConfig(
        arch=by_depth[depth],
        ngf=int(first.shape[0]),
        norm=_norm_from(state, "model.model.1.model.1", "model.model.1.model.2"),
        input_nc=int(first.shape[1]),
        output_nc=int(up.shape[1]),
        use_dropout=False,
    )
