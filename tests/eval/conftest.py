"""Fixtures for the evaluator's tests: tiny policy checkpoints of each goal modality, saved with
the policy package's own writer (untrained: they test plumbing, not skill)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest


def save_tiny_checkpoint(path: Path, goal: str, seed: int = 0, data: dict | None = None) -> Path:
    import torch

    from sketchify.policy.action_tokenizer import ActionTokenizer
    from sketchify.policy.checkpoint import save_policy
    from sketchify.policy.config import resolve_config
    from sketchify.policy.network import PolicyNetwork
    from sketchify.sim.skills import ACTION_NAMES

    torch.manual_seed(seed)
    cfg = resolve_config("tiny", goal=goal, action_dim=len(ACTION_NAMES), layers=1, d_model=32,
                         ff_dim=64, heads=2, history=2)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-0.05, 0.05, (64, len(ACTION_NAMES)))
    actions[:, 6] = rng.choice([-1.0, 1.0], 64)
    actions[:, 7:10] = rng.uniform(-1e-3, 1e-3, (64, 3))
    actions[:, 10] = (np.arange(64) % 32 == 31).astype(float)  # 1 = terminate
    tokenizer = ActionTokenizer.fit(actions, ACTION_NAMES)
    kwargs = {} if data is None else {"data": data}  # None: a checkpoint from before `data`
    save_policy(path, PolicyNetwork(cfg), cfg, tokenizer, {"note": "untrained, tests/eval"}, 0, **kwargs)
    return path


@pytest.fixture(scope="session")
def checkpoints(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("eval-checkpoints")
    return {g: save_tiny_checkpoint(root / f"{g}.safetensors", g) for g in ("sketch", "image", "language")}
