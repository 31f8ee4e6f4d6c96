"""Behavioural cloning of the RT-1 / RT-Sketch policy on relabel shards.

``train(cfg)`` is the whole run; its loop reads top to bottom. Files in ``cfg.out``:
``policy.safetensors`` (the latest weights, with config and action statistics), ``optimizer.
safetensors`` (for ``resume``), ``checkpoints/step-NNNNNN.safetensors`` (periodic copies),
``metrics.jsonl`` (the resolved config first, then one row per logged step) and ``loss.png``.

Determinism: weights are initialised from ``seed``; every step reseeds torch from (seed, rank,
step), and the data stream is a function of the seed alone (``data.py``), so a resumed run replays
the uninterrupted one step for step.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from sketchify.atomic import atomic_write_bytes
from sketchify.hardware import resolve_training_precision
from sketchify.policy.action_tokenizer import ActionTokenizer
from sketchify.policy.checkpoint import (
    PolicyCheckpoint,
    load_optimizer,
    load_policy_checkpoint,
    load_weights,
    resume_checkpoint,
    save_optimizer,
    save_policy,
)
from sketchify.policy.config import PRESETS, PolicyConfig, resolve_config
from sketchify.policy.data import (
    ShardSurvey,
    ShardWindows,
    WindowConfig,
    action_statistics,
    collate,
    find_shards,
    resolve_cameras,
    state_statistics,
    survey,
)
from sketchify.policy.errors import PolicyError
from sketchify.policy.loss_curve import write_loss_curve
from sketchify.policy.network import PolicyNetwork
from sketchify.policy.ranks import RankWatch, collective_timeout, watch_ranks

POLICY_FILE = "policy.safetensors"
RAW_FILE = "policy-raw.safetensors"  # with --ema: the weights being trained (policy.safetensors: their average)
OPTIMIZER_FILE = "optimizer.safetensors"
METRICS_FILE = "metrics.jsonl"
LOSS_CURVE_FILE = "loss.png"

# Per-preset training defaults: (batch size per rank, peak learning rate).
PRESET_TRAINING = {"tiny": (16, 1e-3), "sim": (32, 2e-3), "small": (32, 3e-4), "rt1": (32, 1e-4)}


@dataclass(frozen=True)
class TrainConfig:
    shards: tuple[str, ...]
    out: str
    preset: str = "tiny"
    goal: str = "sketch"
    image_size: int = 0  # 0: the preset's
    steps: int = 1000
    batch_size: int = 0  # 0: the preset's
    lr: float = 0.0  # 0: the preset's
    weight_decay: float = 0.01
    warmup_steps: int = -1  # -1: 5% of the steps, at most 1000
    grad_clip: float = 1.0
    precision: str = "auto"  # "auto" (sketchify.hardware.auto_compute) | "bf16" | "fp32"
    device: str = "cpu"
    seed: int = 0
    checkpoint_every: int = 500
    log_every: int = 1
    workers: int = -1  # DataLoader workers; -1: 0 on CPU, 4 on CUDA
    shuffle_buffer: int = 512
    history: int = 0  # D, frames per window; 0: the preset's
    chunk: int = 0  # actions predicted per step (action chunking); 0: the preset's (1)
    cache_mb: int = 1024  # decoded frames kept in memory per data worker (0: none)
    state: bool = False  # feed the shards' state vectors (proprioception) to the policy
    crop_scale: float = 0.0  # RT-1's random crop side (0: the preset's, 0.95; 1: no crop)
    view: tuple[float, ...] = ()  # (x0, y0, side) of the image the policy sees (empty: the preset's)
    output_stride: int = 0  # EfficientNet's total stride (0: the preset's)
    keypoints: int = -1  # spatial-softmax keypoints, one more token per frame (-1: the preset's; 0: none)
    keypoint_stride: int = 0  # the scale of their map, 4, 8 or 16 (0: the preset's)
    # HL-Gauss targets (Imani & White 2018; Farebrother et al. 2024): a continuous dimension's
    # target is a Gaussian of this many bins' std around its bin instead of the bin alone, so a
    # prediction one bin off costs less than one 100 bins off. 0: RT-1's one-hot cross-entropy.
    label_sigma: float = 0.0
    # Polyak averaging of the weights (as robomimic and Diffusion Policy keep): policy.safetensors
    # holds the average, which eval runs; policy-raw.safetensors the weights being trained, for
    # --resume. The decay's warm-up is min(ema, (1 + step) / (10 + step)). 0: off.
    ema: float = 0.0
    # DrQ's random shift (Kostrikov et al. 2020): every window is padded by this many pixels
    # (edges repeated) and cut back at a random offset, the same for its frames and its goal so
    # that early fusion stays pixel-aligned: a camera nudged, not a goal moved. 0: off.
    shift_px: int = 0
    # The cameras the policy sees (names of the shards' views, or ("all",)); empty: the goal
    # camera alone, as before several cameras. A new run stores them resolved (``resolve_cameras``:
    # the goal camera first; the goal camera alone is ()).
    cameras: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        def bad(key: str, why: str) -> None:
            raise PolicyError(f"train config {key} = {getattr(self, key)!r}: {why}")

        if self.preset not in PRESETS:
            bad("preset", f"must be one of {', '.join(PRESETS)}")
        if self.precision not in ("auto", "bf16", "fp32"):
            bad("precision", 'must be "auto", "bf16" or "fp32"')
        if self.device not in ("cpu", "cuda"):
            bad("device", 'must be "cpu" or "cuda"')
        for key in ("steps", "checkpoint_every", "log_every", "shuffle_buffer"):
            if getattr(self, key) < 1:
                bad(key, "must be at least 1")
        for key in ("history", "chunk", "cache_mb"):
            if getattr(self, key) < 0:
                bad(key, "must not be negative")
        if self.image_size and self.image_size < 32:
            bad("image_size", "must be at least 32 (or 0 for the preset's)")
        if self.label_sigma < 0:
            bad("label_sigma", "must not be negative")
        if not 0.0 <= self.ema < 1.0:
            bad("ema", "must be in [0, 1): the decay of the weights' moving average (0: off)")
        if self.shift_px < 0:
            bad("shift_px", "must not be negative")
        if self.keypoints < -1:
            bad("keypoints", "must be >= 0, or -1 for the preset's")
        if self.batch_size < 0 or self.lr < 0 or self.grad_clip <= 0 or self.weight_decay < 0:
            bad("batch_size" if self.batch_size < 0 else "lr", "must not be negative")
        object.__setattr__(self, "cameras", tuple(str(c) for c in self.cameras))
        if "all" in self.cameras and len(self.cameras) > 1:
            bad("cameras", '"all" stands alone: every camera of the shards')
        if len(set(self.cameras)) != len(self.cameras):
            bad("cameras", "names a camera twice")

    def resolved(self) -> TrainConfig:
        """Every "auto" default replaced by its value (what the metrics and checkpoint record)."""
        batch, lr = PRESET_TRAINING[self.preset]
        return dataclasses.replace(
            self,
            shards=tuple(str(s) for s in self.shards),
            image_size=self.image_size or PRESETS[self.preset].image_size,
            history=self.history or PRESETS[self.preset].history,
            chunk=self.chunk or PRESETS[self.preset].chunk,
            batch_size=self.batch_size or batch,
            lr=self.lr or lr,
            warmup_steps=self.warmup_steps if self.warmup_steps >= 0 else min(1000, self.steps // 20),
            precision=resolve_training_precision(self.precision, self.device),  # the one auto
            workers=self.workers if self.workers >= 0 else (4 if self.device == "cuda" else 0),
        )

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        if not self.cameras:  # one camera: the config echoed (metrics, checkpoints) as before
            del data["cameras"]
        return data


@dataclass(frozen=True)
class TrainResult:
    out: Path
    step: int
    rows: list[dict[str, Any]]


# --- small pieces the loop uses -------------------------------------------------------------


def learning_rate(step: int, cfg: TrainConfig) -> float:
    """Linear warmup to cfg.lr, then cosine decay to 10% of it at cfg.steps."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    progress = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return cfg.lr * (0.1 + 0.45 * (1 + math.cos(math.pi * min(1.0, progress))))


def step_seed(seed: int, rank: int, step: int) -> int:
    return int(np.random.SeedSequence([seed, rank, step]).generate_state(1)[0])


def token_loss(logits: torch.Tensor, tokens: torch.Tensor, valid: torch.Tensor,
               future: torch.Tensor | None = None, continuous: torch.Tensor | None = None,
               sigma: float = 0.0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Cross-entropy over the action tokens of the real (not padded) steps.

    logits (B, D, C*A, K), tokens (B, D, C*A), valid (B, D), future (B, D, C) (which chunk steps
    lie inside the episode; None: all), continuous (C*A,) bool (which tokens are bins of a
    continuous dimension, not classes) -> (loss, correct tokens, counted tokens). With
    ``sigma`` > 0 the continuous tokens' targets are ``smoothed_targets``.
    """
    keep = valid[..., None].expand_as(tokens)  # (B, D, C*A): the tokens that count
    if future is not None:
        keep = keep & future.repeat_interleave(tokens.shape[-1] // future.shape[-1], dim=-1)
    logits, tokens = logits[keep], tokens[keep]  # (M, K), (M,)
    flat = logits.float()
    if sigma > 0 and continuous is not None:
        soft = smoothed_targets(tokens, flat.shape[-1], sigma)
        is_bin = continuous.expand_as(keep)[keep]  # (M,)
        soft = torch.where(is_bin[:, None], soft, F.one_hot(tokens, flat.shape[-1]).float())
        loss = -(soft * F.log_softmax(flat, dim=-1)).sum(-1).mean()
    else:
        loss = F.cross_entropy(flat, tokens)
    correct = (logits.argmax(-1) == tokens).sum()
    return loss, correct, torch.tensor(tokens.numel(), device=tokens.device)


def smoothed_targets(tokens: torch.Tensor, bins: int, sigma: float) -> torch.Tensor:
    """HL-Gauss: (N,) bin indices -> (N, bins) probabilities, the mass of a Gaussian centred on
    each bin's centre with std ``sigma`` bins that falls in each bin (renormalised: the tails
    beyond the first and last bins are folded back in)."""
    edges = torch.arange(bins + 1, device=tokens.device, dtype=torch.float32)  # (K + 1,)
    centre = tokens.float()[:, None] + 0.5
    cdf = torch.special.ndtr((edges[None] - centre) / sigma)  # (N, K + 1)
    mass = cdf[:, 1:] - cdf[:, :-1]
    return mass / mass.sum(-1, keepdim=True)


def optimizer_for(network: nn.Module, cfg: TrainConfig) -> tuple[torch.optim.AdamW, list[str]]:
    """AdamW with weight decay on matrices and conv kernels only (not norms, biases, embeddings)."""
    named = [(n, p) for n, p in network.named_parameters() if p.requires_grad]

    def decays(name: str, p: torch.Tensor) -> bool:
        return p.ndim >= 2 and not any(e in name for e in ("position", "bag", "camera_embedding"))

    decay = [p for n, p in named if decays(n, p)]
    no_decay = [p for n, p in named if not decays(n, p)]
    groups = [{"params": decay, "weight_decay": cfg.weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    # The optimizer's parameter order is decay then no_decay: names listed the same way.
    ids = {id(p): n for n, p in named}
    names = [ids[id(p)] for p in decay + no_decay]
    # fused=True: one kernel for every parameter's update, 1.07-1.2x the samples/s of the sim
    # preset's step on a 2-core EPYC. It walks raw memory, so a resumed run is bit-exact only
    # with each moment restored in its parameter's layout (checkpoint.load_optimizer).
    return torch.optim.AdamW(groups, lr=cfg.lr, betas=(0.9, 0.99), fused=True), names


@dataclass(frozen=True)
class Distributed:
    rank: int
    world_size: int
    device: torch.device
    watch: RankWatch | None = None  # the other ranks on this host (ranks.py); None on one process


def setup_distributed(device: str) -> Distributed:
    """torchrun sets WORLD_SIZE: one process per GPU (NCCL) or per CPU worker (gloo)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if device == "cuda" and not torch.cuda.is_available():
        raise PolicyError("--device cuda: no CUDA device is available (this torch build or machine)")
    if world == 1:
        return Distributed(0, 1, torch.device("cuda" if device == "cuda" else "cpu"))
    import torch.distributed as dist

    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    if device == "cuda":
        torch.cuda.set_device(local_rank)
    if not dist.is_initialized():
        # a collective that waits longer than this is an error, not a hang (ranks.py)
        dist.init_process_group("nccl" if device == "cuda" else "gloo", timeout=collective_timeout())
    dev = torch.device("cuda", local_rank) if device == "cuda" else torch.device("cpu")
    rank, world = dist.get_rank(), dist.get_world_size()
    # a rank that dies ends the others in seconds, with one line naming it
    return Distributed(rank, world, dev, watch_ranks(rank, world))


def all_sum(values: torch.Tensor, dist_info: Distributed) -> torch.Tensor:
    """Sum a tensor over ranks (no-op on one process)."""
    if dist_info.world_size > 1:
        import torch.distributed as dist

        dist.all_reduce(values)
    return values


class MetricsLog:
    """``metrics.jsonl``: a first line with the resolved config, then one row per logged step.

    On resume, rows after the step being resumed (logged after its last checkpoint) are dropped.
    """

    def __init__(self, path: Path, header: dict[str, Any], resume_step: int | None, enabled: bool) -> None:
        self.path, self.enabled, self.rows = path, enabled, []
        if not enabled:
            return
        lines = []
        if resume_step is not None and path.exists():
            for line in path.read_text().splitlines():
                row = json.loads(line)
                if "step" not in row or row["step"] <= resume_step:
                    lines.append(line)
                    if "step" in row:
                        self.rows.append(row)
            lines.append(json.dumps({"resumed": {"step": resume_step, **header}}, sort_keys=True))
        else:
            lines.append(json.dumps(header, sort_keys=True))
        atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())

    def write(self, row: dict[str, Any]) -> None:
        if self.enabled:
            self.rows.append(row)
            with open(self.path, "a") as f:
                f.write(json.dumps(row, sort_keys=True) + "\n")


# --- the run --------------------------------------------------------------------------------


# On --resume these come from the command line; everything else from the run being resumed.
RESUME_OVERRIDES = ("out", "steps", "device", "workers", "checkpoint_every", "log_every", "cache_mb")


def resumed_config(stored: dict[str, Any], requested: TrainConfig) -> TrainConfig:
    """The stored run's config with the fields of RESUME_OVERRIDES taken from ``requested``."""
    try:
        base = TrainConfig(**{**stored, "shards": tuple(stored["shards"])})
    except (KeyError, TypeError) as err:
        raise PolicyError(f"{requested.out}: the checkpoint's train config is unusable: {err}") from err
    return dataclasses.replace(base, **{k: getattr(requested, k) for k in RESUME_OVERRIDES}).resolved()


def _setup_model(cfg: TrainConfig, ckpt: PolicyCheckpoint | None, shards: list[Path],
                 found: ShardSurvey | None
                 ) -> tuple[PolicyNetwork, ActionTokenizer]:
    """The network (restored when resuming) and its action tokenizer (statistics computed once)."""
    if ckpt is not None:
        network = PolicyNetwork(ckpt.policy_config)
        path = Path(cfg.out) / (RAW_FILE if cfg.ema else POLICY_FILE)
        raw = load_policy_checkpoint(path) if cfg.ema else ckpt
        if raw.step != ckpt.step:  # stopped between the raw weights and the optimizer
            raise PolicyError(f"{path}: from step {raw.step}, the run's last whole checkpoint is step "
                              f"{ckpt.step}; no matching pair to resume from")
        load_weights(path, network, raw.state_dict)
        return network, ckpt.action_tokenizer
    actions, names = action_statistics(shards)
    tokenizer = ActionTokenizer.fit(actions, names, bins=PRESETS[cfg.preset].action_bins)
    mean, std = state_statistics(shards) if cfg.state else ((), ())
    assert found is not None, "a new run surveys its shards"
    goal_view = found.goal_view
    torch.manual_seed(cfg.seed)
    network = PolicyNetwork(resolve_config(cfg.preset, goal=cfg.goal, image_size=cfg.image_size,
                                           history=cfg.history, chunk=cfg.chunk,
                                           action_dim=tokenizer.dim, state_mean=tuple(mean),
                                           state_std=tuple(std),
                                           crop_scale=cfg.crop_scale or PRESETS[cfg.preset].crop_scale,
                                           view=tuple(cfg.view) or PRESETS[cfg.preset].view,
                                           goal_view=goal_view,
                                           output_stride=cfg.output_stride or PRESETS[cfg.preset].output_stride,
                                           keypoints=PRESETS[cfg.preset].keypoints if cfg.keypoints < 0 else cfg.keypoints,
                                           keypoint_stride=cfg.keypoint_stride or PRESETS[cfg.preset].keypoint_stride,
                                           cameras=cfg.cameras))
    return network, tokenizer


def _loader(shards: list[Path], tokenizer: ActionTokenizer, pc: PolicyConfig, cfg: TrainConfig,
            dist_info: Distributed, start: int) -> torch.utils.data.DataLoader:
    windows = WindowConfig(
        goal=pc.goal, image_size=pc.image_size, history=pc.history, crop_scale=pc.crop_scale, view=pc.view,
        shuffle_buffer=cfg.shuffle_buffer, seed=cfg.seed,
        instruction_buckets=pc.instruction_buckets, instruction_words=pc.instruction_words,
        cache_mb=cfg.cache_mb, chunk=pc.chunk, state=pc.state_dim > 0, shift_px=cfg.shift_px,
        goal_view=pc.goal_view, cameras=pc.cameras,
    )
    dataset = ShardWindows(shards, tokenizer, windows, dist_info.rank, dist_info.world_size,
                           batch_size=cfg.batch_size, skip_batches=start)
    return torch.utils.data.DataLoader(
        dataset, batch_size=cfg.batch_size, collate_fn=collate, num_workers=cfg.workers,
        pin_memory=dist_info.device.type == "cuda", persistent_workers=cfg.workers > 0,
        worker_init_fn=_worker_init,
    )


def _worker_init(_worker_id: int) -> None:
    import cv2

    cv2.setNumThreads(1)
    torch.set_num_threads(1)


class WeightAverage:
    """An exponential moving average of a network's weights and buffers (BatchNorm's running
    statistics too, as timm's ModelEmaV2 keeps them), held in a second network of the same shape."""

    def __init__(self, network: PolicyNetwork, decay: float, state: dict[str, torch.Tensor] | None = None) -> None:
        self.decay = decay
        self.network = PolicyNetwork(network.cfg).to(next(network.parameters()).device)
        self.network.load_state_dict(network.state_dict() if state is None else state)
        self.network.requires_grad_(False)
        self._pairs: tuple[list[torch.Tensor], list[torch.Tensor], list[torch.Tensor], list[torch.Tensor]] | None = None

    @torch.no_grad()
    def update(self, network: nn.Module, step: int) -> None:
        # Early on the average follows the weights closely: a decay of 0.999 from step 0 would
        # keep the random initialisation in it for thousands of steps.
        d = min(self.decay, (1 + step) / (10 + step))
        if self._pairs is None:  # the tensors themselves, found once (their storage never moves)
            mine, theirs = self.network.state_dict(), network.state_dict()
            floats = [k for k, v in theirs.items() if v.is_floating_point()]
            others = [k for k, v in theirs.items() if not v.is_floating_point()]
            self._pairs = ([mine[k] for k in floats], [theirs[k] for k in floats],
                           [mine[k] for k in others], [theirs[k] for k in others])
        avg, cur, avg_int, cur_int = self._pairs
        torch._foreach_lerp_(avg, cur, 1.0 - d)  # one pass over all of them, not one op each
        for a, c in zip(avg_int, cur_int, strict=True):
            a.copy_(c)


def _checkpoint(out: Path, network: PolicyNetwork, optimizer: torch.optim.Optimizer, names: list[str],
                tokenizer: ActionTokenizer, cfg: TrainConfig, step: int, rows: list[dict[str, Any]],
                data: dict[str, Any], average: WeightAverage | None = None) -> None:
    (out / "checkpoints").mkdir(exist_ok=True)
    served = network if average is None else average.network  # what eval and --resume's policy are
    for path in (out / "checkpoints" / f"step-{step:06d}.safetensors", out / POLICY_FILE):
        save_policy(path, served, network.cfg, tokenizer, cfg.to_dict(), step, data)
    if average is not None:
        save_policy(out / RAW_FILE, network, network.cfg, tokenizer, cfg.to_dict(), step, data)
    save_optimizer(out / OPTIMIZER_FILE, optimizer, names, step)
    write_loss_curve(out / LOSS_CURVE_FILE, [r["step"] for r in rows], [r["loss"] for r in rows],
                     f"{cfg.preset} / {cfg.goal} goals: training loss")


@dataclass
class _Run:
    """What the loop works with, set up by ``_prepare``."""

    cfg: TrainConfig
    dist: Distributed
    network: PolicyNetwork  # the bare network (what is saved)
    model: nn.Module  # the network, DDP-wrapped on several processes
    optimizer: torch.optim.AdamW
    names: list[str]  # parameter names in the optimizer's order
    tokenizer: ActionTokenizer
    start: int
    metrics: MetricsLog
    batches: Iterator[dict[str, torch.Tensor]]
    data: dict[str, Any]  # the checkpoint's record of the shards (``shard_record``)
    average: WeightAverage | None  # --ema
    continuous: torch.Tensor  # (C*A,) bool: tokens that are bins of a continuous dim (chunk major)


def _prepare(cfg: TrainConfig, resume: bool) -> _Run:
    out = Path(cfg.out)
    ckpt = resume_checkpoint(out, POLICY_FILE, OPTIMIZER_FILE) if resume else None
    cfg = resumed_config(ckpt.train_config, cfg) if ckpt else cfg.resolved()
    dist_info = setup_distributed(cfg.device)
    out.mkdir(parents=True, exist_ok=True)
    shards = find_shards(cfg.shards)
    # One pass over the shards' meta.json, only where something needs it (a new model or a
    # checkpoint written before it recorded its shards).
    found = survey(shards) if not (ckpt and ckpt.data) else None
    if ckpt is None:  # a shard without a requested camera stops the run here, before any step
        assert found is not None
        cfg = dataclasses.replace(cfg, cameras=resolve_cameras(cfg.cameras, found))
    network, tokenizer = _setup_model(cfg, ckpt, shards, found)
    network = network.to(dist_info.device)
    optimizer, names = optimizer_for(network, cfg)
    start = load_optimizer(out / OPTIMIZER_FILE, optimizer, names) if ckpt else 0
    if ckpt and start != ckpt.step:
        raise PolicyError(f"{out}: {OPTIMIZER_FILE} is from step {start}, {POLICY_FILE} from {ckpt.step}")
    model: nn.Module = network
    if dist_info.world_size > 1:
        if dist_info.device.type == "cuda":  # one set of BatchNorm statistics across the GPUs
            model = nn.SyncBatchNorm.convert_sync_batchnorm(network)
        model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[dist_info.device.index] if dist_info.device.type == "cuda" else None
        )
    header = {"config": cfg.to_dict(), "policy": network.cfg.to_dict(),
              "action_tokenizer": tokenizer.to_dict(), "world_size": dist_info.world_size}
    metrics = MetricsLog(out / METRICS_FILE, header, start if ckpt else None, dist_info.rank == 0)
    batches = iter(_loader(shards, tokenizer, network.cfg, cfg, dist_info, start))
    continuous = torch.tensor([not d for d in tokenizer.discrete], device=dist_info.device).repeat(network.cfg.chunk)
    data = ckpt.data if ckpt and ckpt.data else shard_record(found, network.cfg)
    average = WeightAverage(network, cfg.ema, ckpt.state_dict if ckpt else None) if cfg.ema else None
    return _Run(cfg, dist_info, network, model, optimizer, names, tokenizer, start, metrics, batches,
                data, average, continuous)


def shard_record(found: ShardSurvey | None, pc: PolicyConfig) -> dict[str, Any]:
    """What the checkpoint records of its shards: the frame size most of their episodes have
    (eval renders at it by default), the view the policy cuts from them and, for several
    cameras, each camera's frame size."""
    assert found is not None
    sizes = found.frame_sizes
    record: dict[str, Any] = {"view": list(pc.view), "goal_view": list(pc.goal_view), "goal_size": found.goal_size}
    if sizes:
        record["frame_size"] = _most_common(sizes)
        record["frame_sizes"] = {f"{h}x{w}": n for (h, w), n in sorted(sizes.items())}
    if pc.cameras:  # only then, so a one-camera checkpoint's record is as before
        record["cameras"] = {c: _most_common(found.camera_sizes.get(c) or {}) for c in pc.cameras}
    return record


def _most_common(sizes: dict[tuple[int, int], int]) -> list[int] | None:
    """The [H, W] most episodes have (the larger on a tie); None: no sizes recorded."""
    return list(max(sizes, key=lambda s: (sizes[s], s))) if sizes else None


def _finish(run: _Run) -> None:
    if run.dist.world_size > 1:
        import torch.distributed as dist

        dist.barrier()  # every rank has finished: one that exits from here on is not a fault
        if run.dist.watch is not None:
            run.dist.watch.disarm()
        dist.barrier()  # no rank exits before all have disarmed
        dist.destroy_process_group()


def train(cfg: TrainConfig, resume: bool = False,
          on_step: Callable[[int, dict[str, Any] | None], None] | None = None) -> TrainResult:
    """Train (or, with ``resume``, continue) the policy; ``on_step(step, row or None)`` after each step."""
    run = _prepare(cfg, resume)
    try:
        return _loop(run, on_step)
    except RuntimeError:
        # A collective fails the moment a dead rank's socket closes, which can be before its
        # pidfd says it exited: give the watch a moment to name it, instead of gloo's error.
        if run.dist.watch is not None:
            run.dist.watch.stop_if_a_rank_died(within_s=5.0)
        raise


def _loop(run: _Run, on_step: Callable[[int, dict[str, Any] | None], None] | None) -> TrainResult:
    cfg, device, model, optimizer = run.cfg, run.dist.device, run.model, run.optimizer
    autocast = torch.autocast(device.type, torch.bfloat16, enabled=cfg.precision == "bf16")
    samples_per_step = cfg.batch_size * run.dist.world_size
    model.train()
    tick, tick_step = time.perf_counter(), run.start
    for step in range(run.start, cfg.steps):
        torch.manual_seed(step_seed(cfg.seed, run.dist.rank, step))  # dropout: a function of the step
        batch = {k: v.to(device, non_blocking=True) for k, v in next(run.batches).items()}
        lr = learning_rate(step, cfg)
        for group in optimizer.param_groups:
            group["lr"] = lr
        with autocast:
            logits = model(batch["frames"], batch.get("goal"), batch.get("instruction"),
                           batch.get("state"))  # (B, D, C*A, K)
        loss, correct, counted = token_loss(logits, batch["tokens"], batch["valid"], batch.get("future"),
                                            run.continuous, cfg.label_sigma)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(run.network.parameters(), cfg.grad_clip)
        optimizer.step()
        if run.average is not None:
            run.average.update(run.network, step)

        done, row = step + 1, None
        if done % cfg.log_every == 0 or done == cfg.steps:
            loss_sum, correct_sum, counted_sum = all_sum(
                torch.stack([loss.detach().float(), correct.float(), counted.float()]), run.dist
            ).tolist()
            elapsed = time.perf_counter() - tick
            row = {"step": done, "loss": loss_sum / run.dist.world_size,
                   "accuracy": correct_sum / max(1.0, counted_sum), "lr": lr,
                   "steps_per_s": (done - tick_step) / elapsed,
                   "samples_per_s": (done - tick_step) * samples_per_step / elapsed}
            run.metrics.write(row)
            tick, tick_step = time.perf_counter(), done
        if run.dist.rank == 0 and (done % cfg.checkpoint_every == 0 or done == cfg.steps):
            _checkpoint(Path(cfg.out), run.network, optimizer, run.names, run.tokenizer, cfg, done,
                        run.metrics.rows, run.data, run.average)
        if on_step is not None:
            on_step(done, row)
    _finish(run)
    return TrainResult(Path(cfg.out), cfg.steps, run.metrics.rows)
