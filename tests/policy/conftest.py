"""Synthetic relabel shards for the policy tests, written with the real ShardWriter + manifest.

Episode e: a block of its own colour slides across a grey table at a constant velocity; the
actions are that velocity (x, y), a gripper that closes half way, and the mode flag
(0 = continue, 1 = terminate on the last step; docs/actions.md). Goal = the last frame (JPEG), sketch = its inverted
Canny edges (PNG), instruction = "push the <colour> block <direction>".
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from sketchify.shards import ShardSample, shard_name, write_manifest, write_shard

COLOURS = {"red": (220, 40, 40), "green": (40, 200, 60), "blue": (40, 70, 230), "yellow": (230, 220, 40),
           "purple": (150, 50, 200), "cyan": (40, 210, 210)}
VELOCITIES = [(2.0, 0.5), (-1.5, 1.0), (0.5, -2.0), (-1.0, -1.0), (1.0, 2.0), (-2.0, 0.0)]
ACTION_NAMES = ["x", "y", "gripper", "mode"]


def _jpeg(rgb: np.ndarray) -> bytes:
    return cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()


def _frame(size: int, centre: tuple[float, float], colour: tuple[int, int, int]) -> np.ndarray:
    img = np.full((size, size, 3), 128, np.uint8)
    half = max(2, size // 8)
    x, y = round(centre[0]), round(centre[1])
    cv2.rectangle(img, (x - half, y - half), (x + half, y + half), colour, -1)
    return img


def synthetic_sample(index: int, frames: int = 8, size: int = 48) -> ShardSample:
    name = list(COLOURS)[index % len(COLOURS)]
    vx, vy = VELOCITIES[index % len(VELOCITIES)]
    scale = size / 48
    start = (size / 2 - vx * scale * frames / 2, size / 2 - vy * scale * frames / 2)
    images = [_frame(size, (start[0] + vx * scale * t, start[1] + vy * scale * t), COLOURS[name])
              for t in range(frames)]
    actions = np.array([[vx, vy, float(t >= frames // 2), 1.0 if t == frames - 1 else 0.0]
                        for t in range(frames)], np.float32)
    sketch = 255 - cv2.Canny(cv2.cvtColor(images[-1], cv2.COLOR_RGB2GRAY), 50, 150)
    key = f"ep_{index:03d}"
    meta = {
        "version": 1, "id": key, "episode_id": key, "source": ["synthetic"],
        "instruction": f"push the {name} block {'right' if vx > 0 else 'left'}",
        "action_names": ACTION_NAMES, "state_names": [], "frames": frames,
        "start_ns": 0, "end_ns": (frames - 1) * 100_000_000,
        "image": {"topic": "/camera", "width": size, "height": size, "format": "jpeg", "stored_as": "jpg"},
        "goal": {"index": frames - 1, "kind": "line", "params": {}, "copied": True},
        "seed": 0, "pipeline": "synthetic", "translator_sha256": None,
    }
    return ShardSample(
        key=key, meta=meta, goal=_jpeg(images[-1]),
        sketch=cv2.imencode(".png", cv2.cvtColor(sketch, cv2.COLOR_GRAY2BGR))[1].tobytes(),
        actions=actions, timestamps=np.arange(frames, dtype=np.int64) * 100_000_000,
        obs=tuple(("jpg", _jpeg(im)) for im in images),
    )


def write_relabel_output(out: Path, samples: list[ShardSample], per_shard: int,
                         tool: str = "tests/policy") -> Path:
    """``samples`` as a relabel-like output directory: shards of ``per_shard`` + manifest.json."""
    out.mkdir(parents=True, exist_ok=True)
    infos = [write_shard(out / shard_name(i // per_shard), samples[i:i + per_shard])
             for i in range(0, len(samples), per_shard)]
    write_manifest(out, {
        "version": 1, "tool": tool, "seed": 0, "inputs": [], "complete": True,
        "config": {"pipeline": {}, "seed": 0, "episodes_per_shard": per_shard, "precision": "fp32"},
        "translator": {"path": None, "sha256": None}, "planned_shards": len(infos),
        "shards": [{**info.to_dict(), "recordings": [], "failures": []} for info in infos],
    })
    return out


def write_synthetic_shards(out: Path, episodes: int = 4, per_shard: int = 2, frames: int = 8,
                           size: int = 48) -> Path:
    """A relabel-like output directory of ``episodes`` synthetic samples."""
    return write_relabel_output(out, [synthetic_sample(i, frames, size) for i in range(episodes)], per_shard)


def token_accuracy(policy, shards: Path) -> float:
    """Fraction of action tokens ``policy`` gets right over every step of every episode, run as a
    robot would (eval mode, centred crop, one ``act`` per frame)."""
    from sketchify.shards import open_shards

    hits = total = 0
    tok = policy.action_tokenizer
    for sample in open_shards(shards):
        policy.reset(sample.sketch_rgb())
        for t in range(len(sample)):
            action = policy.act(sample.frame_rgb(t))
            hits += int((tok.tokenize(action) == tok.tokenize(sample.actions[t])).sum())
            total += action.size
    return hits / total


@pytest.fixture
def shards_dir(tmp_path: Path) -> Path:
    return write_synthetic_shards(tmp_path / "shards")
