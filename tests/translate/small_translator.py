"""A small resnet_9blocks translator and photo-like images, shared by the fast-path tests."""

from __future__ import annotations

import numpy as np
import torch

from sketchify.translate.checkpoints import PreprocessConfig, TranslatorCheckpoint
from sketchify.translate.generators import GeneratorConfig, build_generator


def checkpoint() -> TranslatorCheckpoint:
    """A small resnet_9blocks with varied weights (as test_translator.make_checkpoint)."""
    cfg = GeneratorConfig("resnet_9blocks", 4, "batch", 3, 1)
    torch.manual_seed(0)
    net = build_generator(cfg)
    for m in net.modules():
        if isinstance(m, torch.nn.Conv2d | torch.nn.ConvTranspose2d):
            m.reset_parameters()
            m.weight.data *= 2
        if isinstance(m, torch.nn.BatchNorm2d):
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.3, 0.3)
    state = {k: v.clone() for k, v in net.state_dict().items()}
    return TranslatorCheckpoint("mem.safetensors", "0" * 64, cfg, PreprocessConfig(36), {}, state)


def photos(n: int = 4) -> list[np.ndarray]:
    rng = np.random.default_rng(1)
    out = []
    for i, (h, w) in enumerate([(40, 56), (33, 31), (61, 47), (48, 40)][:n]):
        yy, xx = np.mgrid[0:h, 0:w]
        base = np.stack([np.sin(xx / (3 + c + i)) * np.cos(yy / (4 + i)) for c in range(3)], -1)
        noisy = 127 + 100 * base + rng.normal(0, 12, base.shape)
        out.append(np.clip(noisy, 0, 255).astype(np.uint8))
    return out
