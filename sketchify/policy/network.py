"""The RT-1 / RT-Sketch network: EfficientNet tokens per frame -> Transformer -> action bins.

RT-Sketch's early fusion: the goal (sketch or image) is concatenated with each of the D history
frames along channels, so the 6-channel EfficientNet sees goal and frame together and its tokens
already carry their relation. For language goals (RT-1) the stem takes the frame alone and every
MBConv block is FiLM-conditioned on the instruction embedding.
"""

from __future__ import annotations

import torch
from torch import nn

from sketchify.policy.config import PolicyConfig
from sketchify.policy.efficientnet import EfficientNet
from sketchify.policy.errors import PolicyError
from sketchify.policy.instruction import INSTRUCTION_ENCODERS
from sketchify.policy.keypoints import KeypointToken
from sketchify.policy.token_learner import TokenLearner
from sketchify.policy.transformer import DecoderTransformer, rt1_attention_mask


def pixels_to_input(images: torch.Tensor) -> torch.Tensor:
    """uint8 (..., H, W, 3) -> float (..., 3, H, W) in [-1, 1]."""
    return images.movedim(-1, -3).float().div(127.5).sub(1.0)


class PolicyNetwork(nn.Module):
    """``forward(frames, goal=None, instruction=None, state=None) -> logits (B, D, C * A, bins)``.

    frames: uint8 (B, D, H, W, 3) history, oldest first, or (B, D, K, H, W, 3) for a policy of K
    cameras (``cfg.cameras``, in that order); goal: uint8 (B, H, W, 3) for sketch and
    image goals; instruction: int64 (B, words) hashed word ids for language goals; state: float
    (B, D, S) robot state per frame, when the config has state statistics (one more token per
    frame, from a small MLP of the standardised state).
    The logits at step i only depend on frames 0..i (the mask in ``transformer.py``). With action
    chunking (C = ``cfg.chunk`` > 1) step i predicts the actions of steps i .. i + C - 1, chunk
    major: index j * A + a is dimension a of step i + j; C = 1 is RT-1's (B, D, A, bins).
    """

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        if cfg.action_dim < 1:
            raise PolicyError("policy config action_dim = 0: set it from the data before building")
        self.cfg = cfg
        language = cfg.goal == "language"
        self.instruction = (
            INSTRUCTION_ENCODERS[cfg.instruction_encoder](
                cfg.instruction_buckets, cfg.instruction_dim, cfg.instruction_words
            ) if language else None
        )
        self.efficientnet = EfficientNet(
            cfg.width_mult, cfg.depth_mult, cfg.stem_channels,
            film_dim=cfg.instruction_dim if language else None, output_stride=cfg.output_stride,
            tap_stride=cfg.keypoint_stride,
        )
        self.to_tokens = nn.Conv2d(self.efficientnet.out_channels, cfg.d_model, 1)
        self.token_learner = TokenLearner(cfg.d_model, cfg.tokens_per_frame)
        self.keypoint_token = (
            KeypointToken(self.efficientnet.tap_channels, cfg.keypoints, cfg.d_model) if cfg.keypoints else None
        )
        # Which camera a token came from (several cameras only, so a one-camera network has
        # the parameters, and draws the initial weights, it always had).
        self.camera_embedding = None
        if cfg.cameras:
            self.camera_embedding = nn.Parameter(torch.zeros(cfg.num_cameras, 1, cfg.d_model))
            nn.init.normal_(self.camera_embedding, std=0.02)
        self.state_token = None
        if cfg.state_dim:
            self.state_token = nn.Sequential(
                nn.Linear(cfg.state_dim, cfg.d_model), nn.GELU(), nn.Linear(cfg.d_model, cfg.d_model)
            )
            self.register_buffer("state_mean", torch.tensor(cfg.state_mean), persistent=False)
            self.register_buffer("state_std", torch.tensor(cfg.state_std), persistent=False)
        self.action_queries = nn.Parameter(torch.zeros(1, 1, cfg.chunk * cfg.action_dim, cfg.d_model))
        nn.init.normal_(self.action_queries, std=0.02)
        mask = rt1_attention_mask(cfg.history, cfg.frame_tokens, cfg.chunk * cfg.action_dim)
        self.transformer = DecoderTransformer(
            mask, cfg.d_model, cfg.layers, cfg.heads, cfg.ff_dim, cfg.dropout
        )
        self.head = nn.Linear(cfg.d_model, cfg.action_bins)
        self.use_memory_format(torch.channels_last)

    def use_memory_format(self, memory_format: torch.memory_format) -> None:
        """The convolutions' layout. Channels-last (NHWC, the default) because the frames arrive
        as (H, W, 3) pixels and oneDNN's NHWC kernels train this small EfficientNet 1.1-1.4x
        faster on CPU than NCHW (benchmarks/policy_bench.py); only strides change, not values."""
        self.memory_format = memory_format
        self.to(memory_format=memory_format)
        # The action queries are 4-D but no image: channels-last gave them strides that their
        # gradients do not have, and DDP warned at every run ("Grad strides do not match bucket
        # view strides"). The same values, in the default layout.
        self.action_queries.data = self.action_queries.data.clone(memory_format=torch.contiguous_format)

    def forward(self, frames: torch.Tensor, goal: torch.Tensor | None = None,
                instruction: torch.Tensor | None = None, state: torch.Tensor | None = None) -> torch.Tensor:
        return self.decode(self.encode(frames, goal, instruction, state))

    def encode(self, frames: torch.Tensor, goal: torch.Tensor | None = None,
               instruction: torch.Tensor | None = None, state: torch.Tensor | None = None) -> torch.Tensor:
        """Tokens of each frame, fused with the goal (and its state token):
        (B, D, H, W, 3), or (B, D, K, H, W, 3) for K = ``len(cfg.cameras)`` cameras,
        -> (B, D, S, d_model), S = ``cfg.frame_tokens`` (camera major, then the state's).

        A frame's tokens depend on that frame, its state and the goal only, so inference caches them.
        """
        cfg = self.cfg
        b, d = frames.shape[:2]
        k = cfg.num_cameras
        if cfg.cameras:
            if frames.ndim != 6 or frames.shape[2] != k:
                raise PolicyError(f"this policy sees {k} cameras ({', '.join(cfg.cameras)}): frames must be "
                                  f"(B, D, {k}, H, W, 3), got {tuple(frames.shape)}")
            frames = frames.flatten(1, 2)  # (B, D*K, H, W, 3): every camera's frame through one trunk
        n = d * k  # images per window
        x = pixels_to_input(frames)  # (B, n, 3, H, W)
        cond = None
        if self.instruction is not None:
            if instruction is None:
                raise PolicyError("language goals need instruction ids")
            cond = self.instruction(instruction).repeat_interleave(n, dim=0)  # (B*n, E)
        else:
            if goal is None:
                raise PolicyError(f"{cfg.goal} goals need a goal image")
            g = pixels_to_input(goal)[:, None].expand(-1, n, -1, -1, -1)  # (B, n, 3, H, W)
            x = torch.cat([x, g], dim=2)  # (B, n, 6, H, W): early fusion, every camera with the goal
        x = x.flatten(0, 1)  # (B*n, 6 or 3, H, W)
        if cfg.coord_channels:
            x = torch.cat([x, coordinate_channels(x)], dim=1)  # (B*n, +2, H, W)
        x = x.contiguous(memory_format=self.memory_format)
        features, fine = self.efficientnet.forward_tap(x, cond)  # (B*n, C, h, w), (B*n, Ck, H/k, W/k)
        tokens = self.token_learner(self.to_tokens(features))  # (B*n, S, d_model)
        if self.keypoint_token is not None:
            tokens = torch.cat([tokens, self.keypoint_token(fine)[:, None]], dim=1)  # (B*n, S + 1, d_model)
        if self.camera_embedding is not None:
            tokens = tokens.view(b, d, k, -1, cfg.d_model) + self.camera_embedding.to(tokens.dtype)  # (B, D, K, S, d)
        tokens = tokens.reshape(b, d, -1, cfg.d_model)  # (B, D, K*S, d_model)
        if self.state_token is None:
            return tokens
        if state is None or state.shape != (b, d, cfg.state_dim):
            got = None if state is None else tuple(state.shape)
            raise PolicyError(f"this policy takes a state of {cfg.state_dim} values per frame, got {got}")
        z = (state.to(tokens.dtype) - self.state_mean.to(tokens.dtype)) / self.state_std.to(tokens.dtype)
        return torch.cat([tokens, self.state_token(z)[:, :, None]], dim=2)  # (B, D, S + 1, d_model)

    def decode(self, tokens: torch.Tensor) -> torch.Tensor:
        """(B, D, S, d_model) image tokens -> (B, D, C*A, bins) action logits, step i from steps <= i."""
        cfg = self.cfg
        b, d = tokens.shape[:2]
        queries = self.action_queries.expand(b, d, -1, -1).to(tokens.dtype)  # (B, D, C*A, d_model)
        sequence = torch.cat([tokens, queries], dim=2).flatten(1, 2)  # (B, D*(S+C*A), d_model)
        out = self.transformer(sequence).view(b, d, -1, cfg.d_model)[:, :, cfg.frame_tokens:]
        return self.head(out)  # (B, D, C*A, bins)


def coordinate_channels(x: torch.Tensor) -> torch.Tensor:
    """(N, C, H, W) -> (N, 2, H, W): each pixel's x and y, from -1 (left, top) to 1."""
    n, _, h, w = x.shape
    ys = torch.linspace(-1.0, 1.0, h, dtype=x.dtype, device=x.device)
    xs = torch.linspace(-1.0, 1.0, w, dtype=x.dtype, device=x.device)
    grid = torch.stack(torch.meshgrid(xs, ys, indexing="xy"))  # (2, H, W)
    return grid.expand(n, -1, -1, -1)


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
