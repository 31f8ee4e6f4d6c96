"""``finetune-gan``: fine-tune the translator T (pix2pix generator + discriminator) on paired data.

PhotoSketch's recipe (``scripts/train.sh``): vanilla GAN, lambda_L1 = 200 on the min-L1 over the
references, Adam lr 2e-4 beta1 0.5, a constant learning rate then a linear decay to zero, ResNet-9
generator with batch norm, PhotoSketch's global discriminator. See ``losses.py`` for the objective.

What a run writes under ``OUT``:

- ``metrics.jsonl``: a header line ``{"config": ..., "generator": ..., "data": ...}``, then one line
  per checkpoint (and one at step 0, before any update): step, lr, mean train losses since the
  previous line, and the held-out scores ``heldout_l1`` (min over references of the mean absolute
  difference, images in [-1, 1] as in the training loss) and ``heldout_fscore`` (output and
  references binarized at gray < 128 = stroke, F-score with a 1-pixel tolerance, best over the
  references; see ``fscore``). Held-out images go through the generator one at a time with
  PhotoSketch's test-time semantics, as ``sketchify translate`` runs it;
- ``translator.safetensors``: the latest generator, loadable by ``sketchify translate --translator``;
- ``checkpoints/step_NNNNNNNN.safetensors`` (generator, same format) and
  ``checkpoints/step_NNNNNNNN.state.safetensors`` (discriminator, both networks' full state, both
  optimizers' state tensors, the torch RNG state as uint8, the per-step loss history; the rest as
  JSON metadata): ``--resume`` continues from the latest pair exactly as if never stopped;
- ``samples/step_NNNNNNNN.png``: held-out input | output | references, one row per pair;
- ``loss_curve.png``: train losses per step and held-out L1 per checkpoint.

Every file is written to a temporary name, fsynced and renamed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from safetensors.torch import load as load_safetensors
from torch import nn

from sketchify import __version__
from sketchify.atomic import atomic_write_bytes
from sketchify.errors import ConfigError, located
from sketchify.hardware import TRAIN_PRECISIONS, resolve_training_precision
from sketchify.io import write_png
from sketchify.plots import panel
from sketchify.tensorfile import safetensors_bytes
from sketchify.translate import checkpoints
from sketchify.translate.data import (
    AugmentConfig,
    DataSource,
    DecodedPair,
    Pair,
    PairedTrainingSet,
    find_pairs,
    load_heldout,
    split_heldout,
    to_batch,
)
from sketchify.translate.discriminators import (
    DISCRIMINATORS,
    GLOBAL_INPUT_SIZE,
    build_discriminator,
)
from sketchify.translate.errors import TranslatorError
from sketchify.translate.generators import GENERATORS, NORMS, GeneratorConfig, build_generator
from sketchify.translate.losses import GAN_MODES, GANLoss, mean_over_references, min_l1, real_pairs

log = logging.getLogger("sketchify")

STATE_FORMAT = "sketchify-finetune-state"
STATE_VERSION = 1
# a pixel is a stroke when darker than mid-gray; used for the F-score of outputs and references
STROKE_THRESHOLD = 128
FSCORE_TOLERANCE_PX = 1
# fields a resumed run may change; any other difference from the stored config is an error
RESUMABLE_CHANGES = frozenset({"steps", "checkpoint_every", "keep_checkpoints", "num_threads", "device"})
HISTORY_COLUMNS = ("loss_G", "loss_D", "loss_L1")


@dataclass(frozen=True)
class FinetuneConfig:
    """Everything that decides a fine-tuning run; echoed into metrics.jsonl and checkpoints."""

    data: tuple[DataSource, ...]
    out: Path
    init: Path | None = None  # ours (.safetensors) or a PhotoSketch / pix2pix latest_net_G.pth
    # generator; None: taken from --init, else resnet_9blocks / 64 / batch
    arch: str | None = None
    ngf: int | None = None
    norm: str | None = None
    use_dropout: bool = False
    # discriminator and loss
    netD: str = "global_np"
    ndf: int = 64
    n_layers_D: int = 3
    gan_mode: str = "vanilla"
    lambda_l1: float = 200.0
    # optimisation
    steps: int = 2000
    batch_size: int = 2
    lr: float = 2e-4
    beta1: float = 0.5
    decay_start: int | None = None  # step where the linear decay to 0 begins; None: steps // 2
    # data
    load_size: int = 286
    fine_size: int = 256
    max_rotate_deg: float = 15.0
    flip: bool = True
    color_jitter: float = 0.02
    heldout_fraction: float = 0.1
    heldout_max: int = 64
    # bookkeeping
    checkpoint_every: int = 500
    keep_checkpoints: int = 3
    sample_rows: int = 4
    seed: int = 0
    precision: str = "fp32"  # fp32 | bf16 | auto
    device: str = "cpu"
    num_threads: int | None = None

    def __post_init__(self) -> None:
        if not self.data:
            raise ConfigError("finetune needs at least one --data folder")
        _check(self.arch is None or self.arch in GENERATORS, "arch", self.arch, f"one of {', '.join(GENERATORS)}")
        _check(self.norm is None or self.norm in NORMS, "norm", self.norm, f"one of {', '.join(NORMS)}")
        _check(self.ngf is None or self.ngf >= 1, "ngf", self.ngf, "a positive integer")
        _check(self.netD in DISCRIMINATORS, "netD", self.netD, f"one of {', '.join(DISCRIMINATORS)}")
        _check(self.gan_mode in GAN_MODES, "gan_mode", self.gan_mode, f"one of {', '.join(GAN_MODES)}")
        _check(self.precision in TRAIN_PRECISIONS, "precision", self.precision, "fp32, bf16 or auto")
        for name in ("steps", "batch_size", "ndf", "n_layers_D", "checkpoint_every", "keep_checkpoints",
                     "sample_rows", "heldout_max"):
            _check(getattr(self, name) >= 1, name, getattr(self, name), "a positive integer")
        _check(self.lr > 0 and math.isfinite(self.lr), "lr", self.lr, "a positive number")
        _check(0 <= self.beta1 < 1, "beta1", self.beta1, "in [0, 1)")
        _check(self.lambda_l1 >= 0, "lambda_l1", self.lambda_l1, "a non-negative number")
        _check(0 <= self.heldout_fraction < 1, "heldout_fraction", self.heldout_fraction, "in [0, 1)")
        _check(self.decay_start is None or 0 <= self.decay_start <= self.steps, "decay_start",
               self.decay_start, f"in [0, steps={self.steps}]")
        if self.netD != "patch" and self.fine_size != GLOBAL_INPUT_SIZE:
            raise ConfigError(f"netD {self.netD!r} needs fine_size {GLOBAL_INPUT_SIZE}, not "
                              f"{self.fine_size}: use netD 'patch' for other sizes")
        try:
            self.augment()
        except ValueError as err:
            raise ConfigError(str(err)) from err

    def augment(self) -> AugmentConfig:
        return AugmentConfig(
            load_size=self.load_size, fine_size=self.fine_size, max_rotate_deg=self.max_rotate_deg,
            flip=self.flip, color_jitter=self.color_jitter,
        )

    @property
    def decay_begins(self) -> int:
        return self.steps // 2 if self.decay_start is None else self.decay_start

    def to_json(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["data"] = [d.to_json() for d in self.data]
        out["out"] = str(self.out)
        out["init"] = None if self.init is None else str(self.init)
        return out


def _check(ok: bool, name: str, value: object, expected: str) -> None:
    if not ok:
        raise ConfigError(f"finetune {name} must be {expected}, not {value!r}")


@dataclass
class FinetuneResult:
    """What a run ended with: the last step, the translator file, the metrics rows."""

    step: int
    translator: Path
    metrics: list[dict[str, Any]] = field(default_factory=list)


# ---------------------------------------------------------------------------------------------
# the run


def finetune(cfg: FinetuneConfig, resume: bool = False, progress: bool = True,
             stop_after: int | None = None) -> FinetuneResult:
    """Train for ``cfg.steps`` steps (or until ``stop_after``, with a checkpoint there)."""
    if cfg.num_threads:
        torch.set_num_threads(cfg.num_threads)
    device = torch.device(cfg.device)
    # what runs is what the metrics header and checkpoints record: never "auto"
    cfg = dataclasses.replace(cfg, precision=resolve_training_precision(cfg.precision, cfg.device))
    dtype = _autocast_dtype(cfg.precision, device)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)

    # data: every pair decoded up front, so a bad file stops the run before any training
    train_set, heldout, data_info = load_data(cfg, progress)

    # networks, optimizers, losses
    gen_cfg, init_state = resolve_generator(cfg)
    torch.manual_seed(cfg.seed)
    G = build_generator(gen_cfg).to(device)
    if init_state is not None:
        G.load_state_dict(init_state)
    D = build_discriminator(cfg.netD, gen_cfg.input_nc + gen_cfg.output_nc, cfg.ndf, cfg.n_layers_D,
                            gen_cfg.norm).to(device)
    opt_G = torch.optim.Adam(G.parameters(), lr=cfg.lr, betas=(cfg.beta1, 0.999))
    opt_D = torch.optim.Adam(D.parameters(), lr=cfg.lr, betas=(cfg.beta1, 0.999))
    gan_loss = GANLoss(cfg.gan_mode)

    header = {"config": cfg.to_json(), "generator": gen_cfg.to_dict(), "data": data_info,
              "sketchify": __version__}
    resumed = resume_state(cfg, out, G, D, opt_G, opt_D, device) if resume else None
    if resumed is None:
        start, history, metrics = 0, np.zeros((0, len(HISTORY_COLUMNS)), np.float32), [header]
    else:
        start, history, metrics = resumed
    if start == 0:  # score the starting generator: the "before" of the run
        metrics.append(checkpoint_row(0, cfg, G, heldout, dtype, device, history, out))
        write_metrics(out, metrics)

    G.train()
    D.train()
    end = cfg.steps if stop_after is None else min(cfg.steps, stop_after)
    bar = _progress_bar(start, cfg.steps, progress)
    history = list(history)
    t0 = time.perf_counter()
    for step in range(start, end):
        lr = cfg.lr * lr_factor(step, cfg.steps, cfg.decay_begins)
        for opt in (opt_G, opt_D):
            for group in opt.param_groups:
                group["lr"] = lr
        batch = train_set.batch(cfg.seed, step, cfg.batch_size)
        image = batch.image.to(device)  # (B, 3, S, S)
        refs = batch.refs.to(device)  # (B, L, S, S)
        mask = batch.ref_mask.to(device)  # (B, L)
        with _autocast(device, dtype):
            fake = G(image)  # (B, 1, S, S)

        # D: fakes vs every (image, reference) pair, its real term averaged over the references
        D.requires_grad_(True)
        with _autocast(device, dtype):
            pred_fake = D(torch.cat([image, fake.detach()], dim=1))
            pairs, owner = real_pairs(image, refs, mask)
            pred_real = D(pairs)
        loss_D_fake = gan_loss(pred_fake, False).mean()
        loss_D_real = mean_over_references(gan_loss(pred_real, True), owner, image.shape[0])
        loss_D = 0.5 * (loss_D_fake + loss_D_real)
        opt_D.zero_grad(set_to_none=True)
        loss_D.backward()
        opt_D.step()

        # G: fool D, and come close to the nearest reference
        D.requires_grad_(False)
        with _autocast(device, dtype):
            pred_fake = D(torch.cat([image, fake], dim=1))
        loss_G_gan = gan_loss(pred_fake, True).mean()
        loss_L1 = min_l1(fake, refs, mask)[0].mean()
        loss_G = loss_G_gan + cfg.lambda_l1 * loss_L1
        opt_G.zero_grad(set_to_none=True)
        loss_G.backward()
        opt_G.step()

        history.append([loss_G.item(), loss_D.item(), loss_L1.item()])
        done = step + 1
        bar.update(1)
        bar.set_postfix(G=f"{history[-1][0]:.3f}", D=f"{history[-1][1]:.3f}", L1=f"{history[-1][2]:.4f}")
        if done % cfg.checkpoint_every == 0 or done == end:
            hist = np.asarray(history, np.float32)
            save_checkpoint(out, cfg, gen_cfg, done, G, D, opt_G, opt_D, hist, device)
            metrics.append(checkpoint_row(done, cfg, G, heldout, dtype, device, hist, out,
                                          lr=lr, seconds=time.perf_counter() - t0))
            write_metrics(out, metrics)
            write_loss_curve(out / "loss_curve.png", hist, metrics[1:])
            prune_checkpoints(out, cfg.keep_checkpoints)
    bar.close()
    return FinetuneResult(max(start, end), out / "translator.safetensors", metrics[1:])


def lr_factor(step: int, steps: int, decay_start: int) -> float:
    """1 until ``decay_start``, then linearly down towards 0 at ``steps`` (PhotoSketch's lambda)."""
    if step < decay_start:
        return 1.0
    return 1.0 - (step - decay_start + 1) / (steps - decay_start + 1)


# ---------------------------------------------------------------------------------------------
# setup


def load_data(cfg: FinetuneConfig, progress: bool) -> tuple[PairedTrainingSet, list[DecodedPair], dict]:
    """Find and decode every folder's pairs, split off the held-out ones."""
    pairs, layouts = [], []
    for index, source in enumerate(cfg.data):
        layout, found = find_pairs(source, index)
        layouts.append({"path": str(source.path), "layout": layout, "pairs": len(found),
                        "weight": source.weight})
        pairs += found
    train_pairs, held_pairs = split_heldout(pairs, cfg.heldout_fraction, cfg.heldout_max)
    held_pairs = _interleave_sources(held_pairs)  # the sample grid's first rows show every folder
    train_set = PairedTrainingSet(train_pairs, [d.weight for d in cfg.data], cfg.augment(), progress)
    heldout = load_heldout(held_pairs, cfg.fine_size, progress)
    info = {"sources": layouts, "train_pairs": len(train_pairs),
            "heldout": [p.name for p in held_pairs]}
    log.info("finetune: %d training pairs, %d held out, from %d folder(s)",
             len(train_pairs), len(held_pairs), len(cfg.data))
    return train_set, heldout, info


def _interleave_sources(pairs: Sequence[Pair]) -> list[Pair]:
    """Round-robin over the folders, each folder's pairs in their given order."""
    queues: dict[int, list[Pair]] = {}
    for pair in pairs:
        queues.setdefault(pair.source, []).append(pair)
    out: list[Pair] = []
    for rank in range(max((len(q) for q in queues.values()), default=0)):
        out += [q[rank] for q in queues.values() if rank < len(q)]
    return out


def resolve_generator(cfg: FinetuneConfig) -> tuple[GeneratorConfig, dict[str, torch.Tensor] | None]:
    """The generator's config, and its starting weights when ``--init`` is given."""
    if cfg.init is None:
        gen = GeneratorConfig(arch=cfg.arch or "resnet_9blocks", ngf=cfg.ngf or 64,
                              norm=cfg.norm or "batch", use_dropout=cfg.use_dropout)
        return gen, None
    init = checkpoints.load_translator(Path(cfg.init))
    init_cfg = init.generator
    for name in ("arch", "ngf", "norm", "use_dropout"):
        wanted = getattr(cfg, name)
        if name == "use_dropout" and not wanted:
            continue  # the default: keep what the file has
        if wanted is not None and wanted != getattr(init_cfg, name):
            raise ConfigError(f"--{name} {wanted} does not match --init {cfg.init}, which has "
                              f"{name} {getattr(init_cfg, name)!r}")
    if init_cfg.output_nc != 1 or init_cfg.input_nc != 3:
        raise TranslatorError(located(cfg.init, f"generator maps {init_cfg.input_nc} -> "
                                      f"{init_cfg.output_nc} channels; a translator maps 3 -> 1"))
    log.info("finetune: starting from %s (%s, ngf %d, %s norm, %s layout)", cfg.init, init_cfg.arch,
             init_cfg.ngf, init_cfg.norm, init.source_format)
    return init_cfg, init.state_dict


def _autocast_dtype(precision: str, device: torch.device) -> torch.dtype | None:
    """None for fp32; bf16 when asked, or for ``auto`` where ``hardware.auto_compute`` says the
    hardware runs it natively."""
    resolved = resolve_training_precision(precision, str(device))
    return torch.bfloat16 if resolved == "bf16" else None


def _autocast(device: torch.device, dtype: torch.dtype | None):
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=dtype)


def _progress_bar(start: int, total: int, enabled: bool):
    from sketchify.progress import bar

    return bar(total, "finetune-gan", "step", enabled=enabled, initial=start)


# ---------------------------------------------------------------------------------------------
# held-out scoring


@contextlib.contextmanager
def _inference_semantics(G: nn.Module) -> Iterator[None]:
    """PhotoSketch's test-time behaviour: norm layers in train mode (each image normalised with its
    own statistics when run alone), dropout off; the running statistics are put back afterwards so
    scoring never changes the training run."""
    saved = {k: v.clone() for k, v in G.state_dict().items() if not k.endswith(("weight", "bias"))}
    was_training = G.training
    G.train()
    dropouts = [m for m in G.modules() if isinstance(m, nn.Dropout)]
    for m in dropouts:
        m.eval()
    try:
        with torch.no_grad():
            yield
    finally:
        G.load_state_dict(saved, strict=False)
        G.train(was_training)


def translate_heldout(G: nn.Module, heldout: Sequence[DecodedPair], device: torch.device,
                      dtype: torch.dtype | None) -> list[np.ndarray]:
    """Each held-out image alone through G: uint8 (S, S) sketches."""
    outputs = []
    with _inference_semantics(G):
        for pair in heldout:
            batch = to_batch([pair])
            with _autocast(device, dtype):
                y = G(batch.image.to(device))  # (1, 1, S, S) in [-1, 1]
            gray = ((y[0, 0].float().cpu().numpy() + 1.0) * 127.5).clip(0, 255)
            outputs.append((gray + 0.5).astype(np.uint8))
    return outputs


def heldout_l1(outputs: Sequence[np.ndarray], heldout: Sequence[DecodedPair]) -> float:
    """Mean over pairs of the min over references of the mean |output - reference| in [-1, 1]."""
    scores = []
    for out, pair in zip(outputs, heldout, strict=True):
        diff = np.abs(out[None].astype(np.float32) - pair.sketches.astype(np.float32)) / 127.5
        scores.append(float(diff.reshape(len(pair.sketches), -1).mean(axis=1).min()))
    return float(np.mean(scores))


def fscore(output: np.ndarray, reference: np.ndarray, tolerance: int = FSCORE_TOLERANCE_PX) -> float:
    """F-score of the stroke pixels (gray < 128) of ``output`` against ``reference``.

    A predicted stroke pixel is correct when a reference stroke lies within ``tolerance`` pixels
    (a (2t+1)x(2t+1) square, i.e. 8-neighbourhood for 1 px); recall counts reference stroke pixels
    with a predicted stroke as near. Two blank sketches agree (F = 1).
    """
    pred = output < STROKE_THRESHOLD
    ref = reference < STROKE_THRESHOLD
    if not pred.any() and not ref.any():
        return 1.0
    kernel = np.ones((2 * tolerance + 1, 2 * tolerance + 1), np.uint8)
    ref_near = cv2.dilate(ref.astype(np.uint8), kernel) > 0
    pred_near = cv2.dilate(pred.astype(np.uint8), kernel) > 0
    precision = (pred & ref_near).sum() / max(pred.sum(), 1)
    recall = (ref & pred_near).sum() / max(ref.sum(), 1)
    if precision + recall == 0:
        return 0.0
    return float(2 * precision * recall / (precision + recall))


def heldout_fscore(outputs: Sequence[np.ndarray], heldout: Sequence[DecodedPair]) -> float:
    """Mean over pairs of the best F-score over the pair's references."""
    return float(np.mean([
        max(fscore(out, ref) for ref in pair.sketches)
        for out, pair in zip(outputs, heldout, strict=True)
    ]))


def checkpoint_row(step: int, cfg: FinetuneConfig, G: nn.Module, heldout: Sequence[DecodedPair],
                   dtype: torch.dtype | None, device: torch.device, history: np.ndarray, out: Path,
                   lr: float | None = None, seconds: float | None = None) -> dict[str, Any]:
    """One metrics.jsonl line: mean train losses since the previous row, held-out scores; and the
    sample grid of this step."""
    row: dict[str, Any] = {"step": step}
    since = history[_previous_step(cfg, step):step]
    for k, name in enumerate(HISTORY_COLUMNS):
        row[name] = float(since[:, k].mean()) if len(since) else None
    row["heldout_l1"] = row["heldout_fscore"] = None
    if heldout:
        outputs = translate_heldout(G, heldout, device, dtype)
        row["heldout_l1"] = heldout_l1(outputs, heldout)
        row["heldout_fscore"] = heldout_fscore(outputs, heldout)
        write_sample_grid(out / "samples" / f"step_{step:08d}.png", heldout[: cfg.sample_rows],
                          outputs[: cfg.sample_rows])
    row["lr"] = lr
    row["seconds"] = None if seconds is None else round(seconds, 3)
    return row


def _previous_step(cfg: FinetuneConfig, step: int) -> int:
    return max(0, (step - 1) // cfg.checkpoint_every * cfg.checkpoint_every)


# ---------------------------------------------------------------------------------------------
# checkpoints


def checkpoint_paths(out: Path, step: int) -> tuple[Path, Path]:
    base = out / "checkpoints" / f"step_{step:08d}"
    return base.with_suffix(".safetensors"), base.with_suffix(".state.safetensors")


def save_checkpoint(out: Path, cfg: FinetuneConfig, gen_cfg: GeneratorConfig, step: int,
                    G: nn.Module, D: nn.Module, opt_G: torch.optim.Optimizer,
                    opt_D: torch.optim.Optimizer, history: np.ndarray, device: torch.device) -> None:
    """The generator (translator format) and the training state; the state file goes last, so a
    state file always has its generator next to it."""
    g_path, state_path = checkpoint_paths(out, step)
    g_path.parent.mkdir(parents=True, exist_ok=True)
    training = {"step": step, "finetune": cfg.to_json(), "sketchify": __version__}
    preprocess = checkpoints.PreprocessConfig(load_size=cfg.fine_size)
    for path in (g_path, out / "translator.safetensors"):
        checkpoints.save_translator(path, G, gen_cfg, preprocess=preprocess, training=training)

    tensors: dict[str, torch.Tensor] = {}
    tensors.update(_prefixed("G.", G.state_dict()))
    tensors.update(_prefixed("D.", D.state_dict()))
    groups = {}
    for name, opt in (("opt_G", opt_G), ("opt_D", opt_D)):
        state = opt.state_dict()
        groups[name] = state["param_groups"]
        for index, slots in state["state"].items():
            for slot, value in slots.items():
                tensors[f"{name}.{index}.{slot}"] = value
    tensors["rng.torch"] = torch.get_rng_state()
    if device.type == "cuda":
        tensors["rng.cuda"] = torch.cuda.get_rng_state(device)
    tensors["history"] = torch.from_numpy(np.ascontiguousarray(history, np.float32))
    metadata = {"format": STATE_FORMAT, "version": str(STATE_VERSION), "step": str(step),
                "config": json.dumps(cfg.to_json()), "generator": json.dumps(gen_cfg.to_dict()),
                "param_groups": json.dumps(groups)}
    tensors = {k: v.detach().cpu().contiguous() for k, v in tensors.items()}
    atomic_write(state_path, safetensors_bytes(tensors, metadata))


def _prefixed(prefix: str, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {prefix + k: v for k, v in state.items()}


def latest_checkpoint(out: Path) -> int | None:
    """The highest step with both a generator and a state file, or None."""
    steps = []
    for path in (out / "checkpoints").glob("step_*.state.safetensors"):
        step = int(path.name[5:13])
        if checkpoint_paths(out, step)[0].is_file():
            steps.append(step)
    return max(steps, default=None)


def resume_state(cfg: FinetuneConfig, out: Path, G: nn.Module, D: nn.Module,
                 opt_G: torch.optim.Optimizer, opt_D: torch.optim.Optimizer,
                 device: torch.device) -> tuple[int, np.ndarray, list[dict[str, Any]]] | None:
    """Load the latest checkpoint of ``out`` into the networks and optimizers, restore the RNG;
    (step, loss history, metrics rows up to that step), or None when there is no checkpoint."""
    step = latest_checkpoint(out)
    if step is None:
        log.warning("%s: no checkpoint to resume from, starting at step 0", out)
        return None
    path = checkpoint_paths(out, step)[1]
    try:
        data = path.read_bytes()
        tensors = load_safetensors(data)
        meta = _safetensors_metadata(data)
        if meta.get("format") != STATE_FORMAT:
            raise TranslatorError(located(path, "not a finetune-gan training state"))
        _check_resumable(path, cfg, json.loads(meta["config"]))
        groups = json.loads(meta["param_groups"])
        G.load_state_dict(_unprefixed("G.", tensors))
        D.load_state_dict(_unprefixed("D.", tensors))
        for name, opt in (("opt_G", opt_G), ("opt_D", opt_D)):
            opt.load_state_dict({"state": _optimizer_slots(name, tensors), "param_groups": groups[name]})
    except (OSError, ValueError, KeyError, RuntimeError) as err:
        raise TranslatorError(located(path, f"cannot resume from it: {err}")) from err
    torch.set_rng_state(tensors["rng.torch"])
    if device.type == "cuda" and "rng.cuda" in tensors:
        torch.cuda.set_rng_state(tensors["rng.cuda"], device)
    history = tensors["history"].numpy()
    metrics = [row for row in read_metrics(out) if "config" in row or row.get("step", 0) <= step]
    log.info("finetune: resuming %s at step %d", out, step)
    return step, history, metrics


def _check_resumable(path: Path, cfg: FinetuneConfig, stored: dict[str, Any]) -> None:
    now = cfg.to_json()
    for key in sorted(set(now) | set(stored)):
        if key in RESUMABLE_CHANGES or key == "out":
            continue
        if now.get(key) != stored.get(key):
            raise ConfigError(located(path, f"was trained with {key} = {stored.get(key)!r}, "
                                      f"not {now.get(key)!r}; resume with the same settings"))


def _safetensors_metadata(data: bytes) -> dict[str, str]:
    n = int.from_bytes(data[:8], "little")
    return json.loads(data[8:8 + n]).get("__metadata__", {})


def _unprefixed(prefix: str, tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}


def _optimizer_slots(name: str, tensors: dict[str, torch.Tensor]) -> dict[int, dict[str, torch.Tensor]]:
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in _unprefixed(name + ".", tensors).items():
        index, slot = key.split(".", 1)
        state.setdefault(int(index), {})[slot] = value
    return state


def prune_checkpoints(out: Path, keep: int) -> None:
    """Delete all but the ``keep`` latest checkpoint pairs."""
    steps = sorted({int(p.name[5:13]) for p in (out / "checkpoints").glob("step_*.safetensors")})
    for step in steps[:-keep]:
        for path in checkpoint_paths(out, step):
            path.unlink(missing_ok=True)


# ---------------------------------------------------------------------------------------------
# files


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` durably (temp name, fsync, rename), creating the folder when needed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, data)


def write_metrics(out: Path, rows: Sequence[dict[str, Any]]) -> None:
    text = "".join(json.dumps(row, sort_keys=True) + "\n" for row in rows)
    atomic_write(out / "metrics.jsonl", text.encode("utf-8"))


def read_metrics(out: Path) -> list[dict[str, Any]]:
    path = out / "metrics.jsonl"
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _png(path: Path, bgr: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_png(path, bgr, rgb=False)


def write_sample_grid(path: Path, pairs: Sequence[DecodedPair], outputs: Sequence[np.ndarray],
                      max_refs: int = 3) -> None:
    """input | output | references..., one row per pair, cells at least 128 px."""
    size = pairs[0].image.shape[0]
    scale = max(1, math.ceil(128 / size))
    cell = size * scale
    gap = 4
    n_cols = 2 + min(max_refs, max(len(p.sketches) for p in pairs))
    # gray gaps between the cells, so a white sketch keeps a visible edge
    grid = np.full((len(pairs) * (cell + gap) + gap, n_cols * (cell + gap) + gap, 3), 160, np.uint8)

    def put(r: int, c: int, rgb: np.ndarray) -> None:
        y, x = gap + r * (cell + gap), gap + c * (cell + gap)
        grid[y:y + cell, x:x + cell] = cv2.resize(rgb, (cell, cell), interpolation=cv2.INTER_NEAREST)

    for r, (pair, out) in enumerate(zip(pairs, outputs, strict=True)):
        put(r, 0, pair.image)
        put(r, 1, np.repeat(out[:, :, None], 3, axis=2))
        for k, sketch in enumerate(pair.sketches[:max_refs]):
            put(r, 2 + k, np.repeat(sketch[:, :, None], 3, axis=2))
    _png(path, cv2.cvtColor(grid, cv2.COLOR_RGB2BGR))


def write_loss_curve(path: Path, history: np.ndarray, rows: Sequence[dict[str, Any]]) -> None:
    """Four panels drawn with OpenCV: loss_G, loss_D, loss_L1 per step (light: raw, dark: moving
    average) and the held-out L1 per checkpoint."""
    panels = [(name, history[:, k]) for k, name in enumerate(HISTORY_COLUMNS)]
    held = [(r["step"], r["heldout_l1"]) for r in rows if r.get("heldout_l1") is not None]
    w, h = 480, 300
    canvas = np.full((2 * h, 2 * w, 3), 255, np.uint8)
    for i, (name, values) in enumerate(panels):
        steps = np.arange(1, len(values) + 1, dtype=np.float64)
        panel(canvas[(i // 2) * h:(i // 2 + 1) * h, (i % 2) * w:(i % 2 + 1) * w], name, steps, values,
               smooth=True)
    if held:
        xs, ys = (np.array(v, np.float64) for v in zip(*held, strict=True))
        panel(canvas[h:, w:], "heldout_l1", xs, ys, smooth=False)
    _png(path, canvas)
