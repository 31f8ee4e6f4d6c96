"""Feature statistics the way LeRobot computes them (``lerobot/datasets/compute_stats.py``).

Per episode: min, max, mean, std, count and the quantiles q01, q10, q50, q90, q99 of each numeric
feature over its frames (per dimension), and of each camera over a sample of its frames (per
channel, pixels scaled to [0, 1], shape (3, 1, 1); frames of 300 px or more are strided down to
about 150 px first). Quantiles come from a 5000-bin histogram between the episode's min and max,
interpolated inside the bin, as LeRobot's ``RunningQuantileStats``. Over the dataset
(``aggregate``): min of mins, max of maxes, count-weighted mean, the parallel-algorithm std, and
for the quantiles LeRobot's envelope (the smallest episode value for q <= 50, the largest above).
"""

from __future__ import annotations

import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS = tuple(f"q{round(q * 100):02d}" for q in QUANTILES)
BINS = 5000


def sample_indices(n: int) -> list[int]:
    """LeRobot's frame sample for image stats: n**0.75 frames, at least 100 (or all), at most 10k."""
    low = min(100, n)
    k = max(low, min(int(n**0.75), 10_000))
    return np.round(np.linspace(0, n - 1, k)).astype(int).tolist()


def downsample(img: np.ndarray) -> np.ndarray:
    """(C, H, W) strided to about 150 px when its larger side is 300 px or more."""
    _, h, w = img.shape
    if max(h, w) < 300:
        return img
    step = int(w / 150) if w > h else int(h / 150)
    return img[:, ::step, ::step]


def _quantile(hist: np.ndarray, edges: np.ndarray, target: float) -> float:
    cum = np.cumsum(hist)
    i = int(np.searchsorted(cum, target))
    if i == 0:
        return float(edges[0])
    if i >= len(cum):
        return float(edges[-1])
    before = cum[i - 1]
    inside = cum[i] - before
    if inside == 0:
        return float(edges[i])
    return float(edges[i] + (target - before) / inside * (edges[i + 1] - edges[i]))


def vector_stats(values: np.ndarray, count: int | None = None) -> dict[str, np.ndarray]:
    """Stats of (N, D) samples per dimension; ``count`` overrides N (images count frames)."""
    x = values.reshape(-1, values.shape[-1]).astype(np.float64)  # (N, D)
    n = x.shape[0]
    mean = x.mean(axis=0)
    out = {
        "min": x.min(axis=0),
        "max": x.max(axis=0),
        "mean": mean,
        "std": np.sqrt(np.maximum(0.0, (x**2).mean(axis=0) - mean**2)) if n >= 2 else x.std(axis=0),
        "count": np.array([n if count is None else count]),
    }
    hists = _histograms(x, out["min"], out["max"]) if n >= 2 else []
    for q, key in zip(QUANTILES, QUANTILE_KEYS, strict=True):
        if n < 2:
            out[key] = mean.copy()
            continue
        out[key] = np.array([_quantile(h, e, q * n) for h, e in hists])
    return out


def _histograms(x: np.ndarray, low: np.ndarray, high: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per dimension, BINS equal bins over [min - 1e-10, max + 1e-10] (LeRobot's edges)."""
    out = []
    for d in range(x.shape[1]):
        lo, hi = float(low[d]) - 1e-10, float(high[d]) + 1e-10
        hist, edges = np.histogram(x[:, d], bins=BINS, range=(lo, hi))  # uniform bins: fast path
        out.append((hist, edges))
    return out


def image_stats(frames: list[np.ndarray], repeated: int | None = None) -> dict[str, np.ndarray]:
    """Per-channel stats of RGB uint8 (H, W, 3) frames, LeRobot's sample, scaled to [0, 1].

    ``repeated=n``: ``frames`` is one picture standing for n identical frames (the goal keys),
    whose sample has the same statistics as the picture itself, with LeRobot's count.
    """
    index = [0] if repeated is not None else sample_indices(len(frames))
    picked = [downsample(frames[i].transpose(2, 0, 1)) for i in index]
    pixels = np.stack(picked).transpose(0, 2, 3, 1).reshape(-1, 3)  # (N * H * W, 3)
    count = len(sample_indices(repeated)) if repeated is not None else len(picked)
    stats = vector_stats(pixels, count=count)
    return {k: v if k == "count" else (v / 255.0).reshape(3, 1, 1) for k, v in stats.items()}


def aggregate(per_episode: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """One feature's stats over episodes (LeRobot's ``aggregate_feature_stats``)."""
    means = np.stack([s["mean"] for s in per_episode])
    variances = np.stack([s["std"] ** 2 for s in per_episode])
    counts = np.stack([s["count"] for s in per_episode]).astype(np.float64)
    total = counts.sum(axis=0)
    while counts.ndim < means.ndim:
        counts = counts[..., None]
    mean = (means * counts).sum(axis=0) / total
    var = ((variances + (means - mean) ** 2) * counts).sum(axis=0) / total
    out = {
        "min": np.min(np.stack([s["min"] for s in per_episode]), axis=0),
        "max": np.max(np.stack([s["max"] for s in per_episode]), axis=0),
        "mean": mean,
        "std": np.sqrt(var),
        "count": total.astype(np.int64),
    }
    for key in QUANTILE_KEYS:
        values = np.stack([s[key] for s in per_episode])
        out[key] = values.min(axis=0) if int(key[1:]) <= 50 else values.max(axis=0)
    return out


def to_json(stats: dict[str, np.ndarray]) -> dict[str, list]:
    return {k: np.asarray(v).tolist() for k, v in stats.items()}
