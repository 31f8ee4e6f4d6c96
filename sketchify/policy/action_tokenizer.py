"""RT-1's action tokenizer: each action dimension -> one of ``bins`` tokens.

A continuous dimension is clipped to its [low, high] (the dataset's min and max, computed once and
stored in the checkpoint) and cut into ``bins`` uniform bins; a token decodes to its bin's centre,
so a round trip is off by at most half a bin. A discrete dimension (the mode flag: 0 continue, 1
terminate, docs/actions.md) is a class: its integer value is the token itself.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sketchify.policy.errors import PolicyError

DISCRETE_NAMES = ("mode", "terminate", "terminate_episode")
READOUTS = ("mode", "mean")  # how a token distribution becomes an action (ActionTokenizer.decode)
READOUT_WINDOW = 8  # bins either side of the most likely one that ``mean`` averages over


@dataclass(frozen=True)
class ActionTokenizer:
    low: tuple[float, ...]
    high: tuple[float, ...]
    discrete: tuple[bool, ...]
    names: tuple[str, ...]
    bins: int = 256

    def __post_init__(self) -> None:
        a = len(self.low)
        if not (len(self.high) == len(self.discrete) == len(self.names) == a) or a == 0:
            raise PolicyError(f"action tokenizer: low/high/discrete/names lengths differ or are 0 ({a})")
        for name, lo, hi in zip(self.names, self.low, self.high, strict=True):
            if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
                raise PolicyError(f"action tokenizer: dim {name!r} needs low < high, got [{lo}, {hi}]")

    @property
    def dim(self) -> int:
        return len(self.low)

    @classmethod
    def fit(cls, actions: np.ndarray, names: Sequence[str] | None = None, bins: int = 256,
            discrete_names: Sequence[str] = DISCRETE_NAMES) -> ActionTokenizer:
        """Statistics of ``actions`` (N, A): per-dim [min, max]; dims named in ``discrete_names``
        are classes and must hold integers in [0, bins)."""
        actions = np.asarray(actions, np.float64)
        if actions.ndim != 2 or actions.shape[0] == 0:
            raise PolicyError(f"action tokenizer: need actions (N, A) with N > 0, got {actions.shape}")
        if not np.isfinite(actions).all():
            raise PolicyError("action tokenizer: actions contain NaN or infinity")
        a = actions.shape[1]
        names = tuple(names) if names else tuple(f"a{i}" for i in range(a))
        if len(names) != a:
            raise PolicyError(f"action tokenizer: {len(names)} action names for {a} dims")
        discrete = tuple(n.lower() in discrete_names for n in names)
        low, high = actions.min(0), actions.max(0)
        for i, name in enumerate(names):
            if discrete[i]:
                col = actions[:, i]
                if (col != np.round(col)).any() or low[i] < 0 or high[i] >= bins:
                    raise PolicyError(f"action tokenizer: discrete dim {name!r} needs integers in [0, {bins})")
                low[i], high[i] = 0.0, float(bins)
            elif high[i] - low[i] < 1e-6:  # a constant dim: any bin decodes close to it
                low[i], high[i] = low[i] - 0.5, high[i] + 0.5
        return cls(tuple(map(float, low)), tuple(map(float, high)), discrete, names, bins)

    def _arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.array(self.low), np.array(self.high), np.array(self.discrete)

    def tokenize(self, actions: np.ndarray) -> np.ndarray:
        """float (..., A) -> int64 (..., A) tokens in [0, bins)."""
        low, high, discrete = self._arrays()
        x = np.asarray(actions, np.float64)
        continuous = np.floor((np.clip(x, low, high) - low) / (high - low) * self.bins)
        tokens = np.where(discrete, np.round(x), continuous)
        return np.clip(tokens, 0, self.bins - 1).astype(np.int64)

    def detokenize(self, tokens: np.ndarray) -> np.ndarray:
        """int (..., A) tokens -> float32 (..., A) actions (bin centres; classes as their value)."""
        low, high, discrete = self._arrays()
        t = np.asarray(tokens, np.float64)
        centres = low + (t + 0.5) * (high - low) / self.bins
        return np.where(discrete, t, centres).astype(np.float32)

    def decode(self, probs: np.ndarray, readout: str = "mode", window: int = READOUT_WINDOW) -> np.ndarray:
        """float (A, bins) token distributions -> float32 (A,) actions. ``mode``: the most likely
        token's bin centre (RT-1). ``mean``: for a continuous dim, the expected bin centre over the
        bins within ``window`` of the most likely one (renormalised), so the action moves by less
        than a bin as the distribution shifts, without averaging across two far-apart modes; a
        discrete dim (a class) always takes its most likely token."""
        probs = np.asarray(probs, np.float64)
        mode = probs.argmax(-1)
        if readout == "mode":
            return self.detokenize(mode)
        if readout != "mean":
            raise PolicyError(f"action readout {readout!r}: expected one of {', '.join(READOUTS)}")
        low, high, discrete = self._arrays()
        k = np.arange(self.bins)
        near = np.abs(k[None] - mode[:, None]) <= window  # (A, bins)
        w = np.where(near, probs, 0.0)
        expected = (w * k[None]).sum(-1) / w.sum(-1)  # a fractional token index
        centres = low + (expected + 0.5) * (high - low) / self.bins
        return np.where(discrete, mode, centres).astype(np.float32)

    def bin_width(self) -> np.ndarray:
        low, high, _ = self._arrays()
        return (high - low) / self.bins

    def to_dict(self) -> dict[str, Any]:
        return {"low": list(self.low), "high": list(self.high), "discrete": list(self.discrete),
                "names": list(self.names), "bins": self.bins}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ActionTokenizer:
        try:
            return cls(tuple(map(float, data["low"])), tuple(map(float, data["high"])),
                       tuple(map(bool, data["discrete"])), tuple(map(str, data["names"])),
                       int(data["bins"]))
        except (KeyError, TypeError, ValueError) as err:
            raise PolicyError(f"action tokenizer: bad stored statistics: {err}") from err
