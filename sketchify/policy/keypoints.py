"""Spatial-softmax keypoints (Levine et al. 2016; robomimic's and Diffusion Policy's image
encoders): a feature map -> where each of K learned features is strongest, as (x, y) in [-1, 1].

RT-1's tokens are TokenLearner's weighted averages of a 1/32-scale map: at the CPU recipe's 80 px
that map is 3 x 3, a cell ~24 cm of counter, and where an object stands has to survive inside
the features. A keypoint is an expectation over a finer map (1/8 scale, 10 x 10 at 80 px, or
1/4 with the 1/8 map beside it: ``keypoint_stride``) and
is continuous, so it can place the hand and the object to a fraction of a cell: the precision a
grasp needs. The policy gets them as one more token per frame.
"""

from __future__ import annotations

import torch
from torch import nn


class KeypointToken(nn.Module):
    """``(N, C, H, W) -> (N, d_model)``: K spatial-softmax keypoints, embedded as one token."""

    def __init__(self, channels: int, keypoints: int, d_model: int) -> None:
        super().__init__()
        # A 3x3 conv first: the stride-8 blocks of a narrow network are few channels (16 in the
        # recipe's), too few for a 1x1 map to pick out "the object the goal moved".
        self.features = nn.Sequential(
            nn.Conv2d(channels, 2 * keypoints, 3, padding=1), nn.SiLU(), nn.Conv2d(2 * keypoints, keypoints, 1)
        )
        self.log_temperature = nn.Parameter(torch.zeros(()))  # learned sharpness of the softmax
        self.embed = nn.Sequential(nn.Linear(2 * keypoints, d_model), nn.GELU(), nn.Linear(d_model, d_model))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.embed(self.points(x).flatten(1))

    def points(self, x: torch.Tensor) -> torch.Tensor:
        """(N, K, 2): each keypoint's expected (x, y), -1 = left / top, 1 = right / bottom."""
        h, w = x.shape[-2:]
        logits = self.features(x).flatten(2) / self.log_temperature.exp()  # (N, K, HW)
        weights = logits.float().softmax(dim=-1).to(x.dtype)
        ys = torch.linspace(-1.0, 1.0, h, dtype=x.dtype, device=x.device)
        xs = torch.linspace(-1.0, 1.0, w, dtype=x.dtype, device=x.device)
        grid = torch.stack(torch.meshgrid(xs, ys, indexing="xy"), dim=-1).reshape(h * w, 2)  # (HW, 2)
        return weights @ grid
