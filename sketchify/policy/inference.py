"""Running a trained policy: ``Policy.load(ckpt)``, ``reset(goal)``, ``act(observation)``.

The policy keeps its own history of the last D observations (padded at the start of an episode by
repeating the first, as in training) and caches each frame's image tokens, so one ``act`` runs
EfficientNet on the new frame only, then the Transformer on the D x 8 cached tokens.

With action chunking (``cfg.chunk`` = C > 1) every step predicts the next C actions; the action
for the current step is the temporal ensemble of ACT (Zhao et al. 2023): the token distributions
that the last C steps predicted for it, weighted ``exp(-ensemble_decay * age)`` (newest first),
summed, and the most likely token of each dimension taken. The policy stays closed-loop (a new
prediction every step) while overlapping chunks smooth out single-step errors.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sketchify.policy.action_tokenizer import READOUTS, ActionTokenizer
from sketchify.policy.checkpoint import load_policy_checkpoint, load_weights
from sketchify.policy.errors import PolicyError
from sketchify.policy.instruction import instruction_ids
from sketchify.policy.network import PolicyNetwork
from sketchify.policy.preprocess import centre_box, crop_resize, relative_to

ENSEMBLE_DECAY = 0.5  # ACT's temporal ensemble: the chunk predicted k steps ago weighs exp(-0.5 k)


class Policy:
    def __init__(self, network: PolicyNetwork, action_tokenizer: ActionTokenizer,
                 device: str = "cpu", info: dict[str, Any] | None = None,
                 ensemble_decay: float = ENSEMBLE_DECAY, readout: str = "mode") -> None:
        self.network = network.to(device).eval()
        self.cfg = network.cfg
        self.action_tokenizer = action_tokenizer
        self.device = torch.device(device)
        # ``cameras``: the frames ``act`` needs, by camera name ([]: one camera's frame, an array).
        self.info = {**(info or {}), "cameras": list(self.cfg.cameras)}
        self._goal: torch.Tensor | None = None
        self._instruction: torch.Tensor | None = None
        self._tokens: deque[torch.Tensor] = deque(maxlen=self.cfg.history)
        # Token distributions (C, A, K) of the last C chunk predictions, oldest first.
        self._chunks: deque[torch.Tensor] = deque(maxlen=self.cfg.chunk)
        self.ensemble_decay = ensemble_decay
        if readout not in READOUTS:
            raise PolicyError(f"action readout {readout!r}: expected one of {', '.join(READOUTS)}")
        self.readout = readout  # ActionTokenizer.decode: "mode" (RT-1's argmax) or "mean"

    @classmethod
    def load(cls, path: str | Path, device: str = "cpu", readout: str = "mode",
             ensemble_decay: float = ENSEMBLE_DECAY) -> Policy:
        ckpt = load_policy_checkpoint(path)
        network = PolicyNetwork(ckpt.policy_config)
        load_weights(path, network, ckpt.state_dict)
        info = {"path": str(path), "step": ckpt.step, "train_config": ckpt.train_config, "data": ckpt.data}
        return cls(network, ckpt.action_tokenizer, device, info, ensemble_decay=ensemble_decay, readout=readout)

    @property
    def goal_modality(self) -> str:
        return self.cfg.goal

    def _image(self, image: np.ndarray, what: str, goal: bool = False, whole: bool = False) -> torch.Tensor:
        image = np.asarray(image)
        if image.ndim == 2 and image.dtype == np.uint8:  # a grey sketch, as the translator writes
            image = np.repeat(image[:, :, None], 3, axis=2)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise PolicyError(f"{what} must be uint8 (H, W, 3) RGB, got {image.dtype} {image.shape}")
        # ``whole``: a camera other than the goal camera, whose crop is of its whole image (data.py)
        box = centre_box(self.cfg.crop_scale) if whole else centre_box(self.cfg.crop_scale, self.cfg.view)
        if goal:  # a goal image shows only the goal's view of the frame (relabel's [goal] view)
            box = relative_to(self.cfg.goal_view, box)
        pixels = crop_resize(image, box, self.cfg.image_size)
        return torch.from_numpy(pixels).to(self.device)[None]  # (1, S, S, 3)

    def reset(self, goal: np.ndarray | str) -> None:
        """Start an episode towards ``goal``: uint8 (H, W, 3) RGB or (H, W) grey sketch / image,
        or an instruction for language policies."""
        self._tokens.clear()
        self._chunks.clear()
        if self.cfg.goal == "language":
            if not isinstance(goal, str):
                raise PolicyError("this policy takes language goals: reset(goal) needs a str")
            ids = instruction_ids(goal, self.cfg.instruction_buckets, self.cfg.instruction_words)
            self._instruction = torch.from_numpy(ids).to(self.device)[None]  # (1, words)
        else:
            if isinstance(goal, str):
                raise PolicyError(f"this policy takes {self.cfg.goal} goals: reset(goal) needs an image")
            self._goal = self._image(goal, "goal", goal=True)

    @torch.inference_mode()
    def act(self, observation: np.ndarray | Mapping[str, np.ndarray], state: np.ndarray | None = None) -> np.ndarray:
        """The action (float32 (A,), de-tokenized) for ``observation``, uint8 (H, W, 3) RGB (a
        dict of camera name -> such a frame for a policy of several cameras, ``info["cameras"]``),
        and the robot's ``state`` (S,) at that frame when the policy was trained with one."""
        if self._goal is None and self._instruction is None:
            raise PolicyError("call reset(goal) before act(observation)")
        frame = self._frame(observation)  # (1, 1, S, S, 3) or (1, 1, K, S, S, 3)
        state_t = None
        if self.cfg.state_dim:
            if state is None:
                raise PolicyError(f"this policy takes the robot state ({self.cfg.state_dim} values) with each frame")
            state_t = torch.as_tensor(np.asarray(state, np.float32), device=self.device).view(1, 1, -1)
        tokens = self.network.encode(frame, self._goal, self._instruction, state_t)  # (1, 1, T, d_model)
        if not self._tokens:  # episode start: the first frame fills the history
            self._tokens.extend([tokens] * (self.cfg.history - 1))
        self._tokens.append(tokens)
        logits = self.network.decode(torch.cat(list(self._tokens), dim=1))  # (1, D, C*A, bins)
        if self.cfg.chunk == 1:
            if self.readout == "mode":
                return self.action_tokenizer.detokenize(logits[0, -1].argmax(-1).cpu().numpy())
            return self.action_tokenizer.decode(logits[0, -1].float().softmax(-1).cpu().numpy(), self.readout)
        chunk = logits[0, -1].float().view(self.cfg.chunk, self.cfg.action_dim, -1)  # (C, A, bins)
        self._chunks.append(chunk.softmax(-1))
        ensemble = temporal_ensemble(list(self._chunks), self.ensemble_decay)  # (A, bins)
        return self.action_tokenizer.decode(ensemble.cpu().numpy(), self.readout)

    def _frame(self, observation: np.ndarray | Mapping[str, np.ndarray]) -> torch.Tensor:
        cameras = self.cfg.cameras
        if not cameras:
            if isinstance(observation, Mapping):
                raise PolicyError("this policy sees one camera: act(observation) takes its frame, not a dict")
            return self._image(observation, "observation")[:, None]  # (1, 1, S, S, 3)
        if not isinstance(observation, Mapping) or set(observation) != set(cameras):
            got = sorted(observation) if isinstance(observation, Mapping) else "one array"
            raise PolicyError(f"this policy sees cameras {', '.join(cameras)}: act(observation) takes a dict "
                              f"of their frames, got {got}")
        frames = [self._image(observation[c], f"observation {c}", whole=k > 0) for k, c in enumerate(cameras)]
        return torch.stack(frames, dim=1)[:, None]  # (1, 1, K, S, S, 3)


def temporal_ensemble(chunks: list[torch.Tensor], decay: float) -> torch.Tensor:
    """ACT's temporal ensemble: the (C, A, K) token distributions of the last chunk predictions,
    oldest first -> (A, K) scores of the current step's tokens: what each chunk predicted for
    this step, weighted exp(-decay * age) (the newest weighs 1). Not normalised: the argmax and
    ``ActionTokenizer.decode`` (which renormalises its window) need no more, and the sum is
    made exactly as before there was a choice of decay, so old results stay bit for bit."""
    ensemble = torch.zeros_like(chunks[-1][0])
    for age, probs in enumerate(reversed(chunks)):  # the chunk made ``age`` steps ago
        ensemble += math.exp(-decay * age) * probs[age]
    return ensemble
