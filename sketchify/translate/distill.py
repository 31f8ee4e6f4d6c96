"""Distil the translator T into a small, fast student trained on the teacher's own sketches.

A user with PhotoSketch-class weights (resnet_9blocks, ngf 64: ~98 GFLOP per 256x256 image) and
tens of thousands of episodes is bound by T. The student (default ``resnet_6blocks:16``: ~20x
fewer FLOPs by estimate; at 256x256 6.4x the speed in bf16 on AMX, 10.6x in fp32 Winograd)
learns to draw what the teacher draws on the user's own frames -- images from folders, or
frames of recordings -- so it only needs to be good where it will be used.

Data: every frame is resized (PIL-bicubic) to the teacher's load size and translated once by the
teacher, exactly as ``sketchify translate`` would at load size; a deterministic share, chosen by a
hash of each frame's name, is held out. Training: random crops (``crop``) and flips of the pairs,
L1 to the teacher's sketch with stroke pixels (gray < 128) weighted ``stroke_weight`` times more
(sketches are mostly white: plain L1 rewards a blank page), Adam, the learning rate decaying
linearly to zero over the second half. The student normalizes per image (``instance`` norm by
default), the semantics inference gives it, so what it learns is what relabel gets.

Scores, on the held-out frames, with the student loaded back from its checkpoint and run by the
same ``Translator`` relabel uses: F-score of its strokes against the teacher's (``finetune.fscore``,
1 px tolerance) and the mean gray-level difference; speed: teacher and student forward passes at
load size on the same frames and threads, side by side, after a warm-up each.

Outputs in ``out``: ``student.safetensors`` (our checkpoint: ``relabel --translator`` takes it),
``metrics.jsonl`` (a header, one row per evaluation, a final row with the speed-up),
``loss_curve.png`` and ``samples.png`` (input | teacher | student per held-out frame).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch import nn

from sketchify import __version__
from sketchify.atomic import atomic_write_bytes
from sketchify.errors import ConfigError
from sketchify.hardware import PRECISIONS, resolve_training_precision
from sketchify.io import write_png
from sketchify.plots import panel
from sketchify.translate.checkpoints import PreprocessConfig, save_translator
from sketchify.translate.errors import TranslatorError
from sketchify.translate.finetune import fscore
from sketchify.translate.generators import GENERATORS, NORMS, GeneratorConfig, build_generator
from sketchify.translate.resample import resize_bicubic
from sketchify.translate.translator import Translator

STUDENT_DEFAULT = "resnet_6blocks:16"  # >= 6x a resnet_9blocks:64 at 256^2, bf16 and fast
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".ppm", ".webp", ".tif", ".tiff")
STROKE = 128  # gray below this is a stroke, as finetune.fscore counts it


def parse_student(spec: str) -> tuple[str, int]:
    """``ARCH[:NGF]`` -> (arch, ngf); ngf defaults to 32."""
    arch, _, ngf = spec.partition(":")
    if arch not in GENERATORS:
        raise ConfigError(f"--student {spec!r}: arch must be one of {', '.join(GENERATORS)}")
    if ngf and not (ngf.isdigit() and int(ngf) >= 1):
        raise ConfigError(f"--student {spec!r}: NGF must be a positive integer")
    return arch, int(ngf or 32)


@dataclass(frozen=True)
class DistillConfig:
    teacher: str
    out: str
    images: tuple[str, ...] = ()
    recordings: tuple[str, ...] = ()
    student: str = STUDENT_DEFAULT
    norm: str = "instance"
    steps: int = 2000
    batch_size: int = 4
    crop: int = 128  # training crop side; 0: whole load-size frames
    lr: float = 1e-3
    stroke_weight: float = 4.0
    heldout_fraction: float = 0.1
    frame_stride: int = 10  # of recordings: every n-th frame
    max_frames: int = 4000
    eval_every: int = 500
    samples: int = 4
    seed: int = 0
    precision: str = "auto"  # of the teacher's labels and of scoring (training: its autocast twin)
    threads: int | None = None

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> None:
            raise ConfigError(f"distill {name} = {getattr(self, name)!r}: {why}")

        if bool(self.images) == bool(self.recordings):
            raise ConfigError("distill needs --images DIR... or --recordings IN... (one of them)")
        parse_student(self.student)
        if self.norm not in NORMS:
            bad("norm", f"must be one of {', '.join(NORMS)}")
        if self.precision not in PRECISIONS:
            bad("precision", f"must be one of {', '.join(PRECISIONS)}")
        for name in ("steps", "batch_size", "frame_stride", "max_frames", "eval_every", "samples"):
            if getattr(self, name) < 1:
                bad(name, "must be at least 1")
        if self.crop < 0 or (self.crop and self.crop % 4):
            bad("crop", "must be 0 or a positive multiple of 4")
        if not (self.lr > 0 and math.isfinite(self.lr)) or self.stroke_weight < 0:
            bad("lr" if not self.lr > 0 else "stroke_weight", "must be positive")
        if not 0 < self.heldout_fraction < 1:
            bad("heldout_fraction", "must be in (0, 1)")

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Frames:
    """Frames at the teacher's load size and the teacher's sketches of them."""

    names: list[str]
    images: np.ndarray  # (N, S, S, 3) uint8
    sketches: np.ndarray  # (N, S, S) uint8


@dataclass
class DistillResult:
    student: Path
    rows: list[dict[str, Any]]
    final: dict[str, Any]


# --------------------------------------------------------------------------------- data


def iter_inputs(cfg: DistillConfig) -> Iterator[tuple[str, np.ndarray]]:
    """(name, RGB) of every image under ``images``, or every ``frame_stride``-th recording frame.
    A name is where the frame is *within* its input (a path relative to the directory given, a
    file's own name), never where that input lies: the held-out split hashes names, and the same
    frames copied elsewhere must split the same way."""
    if cfg.images:
        for path, name in _image_files(cfg.images):
            bgr = cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
            if bgr is None:
                raise TranslatorError(f"{path}: not a readable image")
            yield name, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        return
    from sketchify.episodes import find_recordings, read_recording

    for path in find_recordings(cfg.recordings):
        for episode in read_recording(path):
            for t in range(0, len(episode.frames), cfg.frame_stride):
                yield f"{Path(path).name}#{episode.id}/{t:06d}", episode.frames[t].rgb()


def _image_files(inputs: Sequence[str]) -> list[tuple[Path, str]]:
    """(path, name within its input) of every image of ``inputs``."""
    files: list[tuple[Path, str]] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found = sorted(f for f in p.rglob("*") if f.suffix.lower() in IMAGE_SUFFIXES)
            files += [(f, f.relative_to(p).as_posix()) for f in found]
        elif p.is_file():
            files.append((p, p.name))
        else:
            raise TranslatorError(f"{p}: no such file or directory")
    if not files:
        raise TranslatorError(f"{', '.join(inputs)}: no images ({', '.join(IMAGE_SUFFIXES)})")
    return files


def label_frames(cfg: DistillConfig, teacher: Translator, progress: bool = False) -> Frames:
    """Resize every input to the teacher's load size and let the teacher sketch it."""
    size = teacher.load_size
    names, images = [], []
    for name, rgb in iter_inputs(cfg):
        names.append(name)
        images.append(resize_bicubic(rgb, size, size))
        if len(names) >= cfg.max_frames:
            break
    if len(names) < 2:
        raise TranslatorError(f"distill needs at least 2 frames (one to hold out), got {len(names)}")
    stack = np.stack(images)
    sketches = []
    with _bar(progress, len(stack), "distill: teacher labels", "img") as bar:
        for k in range(0, len(stack), teacher.batch_size):
            sketches.append(teacher.forward_uint8(stack[k : k + teacher.batch_size]))
            bar.update(len(sketches[-1]))
    return Frames(names, stack, np.concatenate(sketches))


def _bar(enabled: bool, total: int, desc: str, unit: str) -> Any:
    from sketchify.progress import bar

    return bar(total, desc, unit, enabled=enabled)


def split(names: Sequence[str], fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """(train, held-out) indices, by a hash of each name (finetune-gan's ``heldout_score``):
    stable as frames come and go."""
    from sketchify.translate.data import heldout_score

    score = np.array([heldout_score(n) for n in names])
    held = score < fraction
    if held.all() or not held.any():  # tiny sets: the lowest-scoring frame, never all of them
        held = np.zeros(len(names), bool)
        held[int(np.argmin(score))] = True
    return np.flatnonzero(~held), np.flatnonzero(held)


# ----------------------------------------------------------------------------- training


def _to_input(images: np.ndarray) -> torch.Tensor:  # (B, S, S, 3) uint8 -> (B, 3, S, S) [-1, 1]
    return torch.from_numpy(images).permute(0, 3, 1, 2).float().div(127.5).sub(1.0)


def _to_target(sketches: np.ndarray) -> torch.Tensor:  # (B, S, S) uint8 -> (B, 1, S, S) [-1, 1]
    return torch.from_numpy(sketches)[:, None].float().div(127.5).sub(1.0)


def sample_batch(frames: Frames, train: np.ndarray, cfg: DistillConfig,
                 rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
    """A random batch of pairs, each cropped (same window) and maybe flipped."""
    size = frames.images.shape[1]
    crop = min(cfg.crop or size, size)
    pick = rng.choice(train, cfg.batch_size, replace=len(train) < cfg.batch_size)
    xs, ys = [], []
    for i in pick:
        y0, x0 = (int(v) for v in rng.integers(0, size - crop + 1, 2))
        img = frames.images[i, y0 : y0 + crop, x0 : x0 + crop]
        sk = frames.sketches[i, y0 : y0 + crop, x0 : x0 + crop]
        if rng.random() < 0.5:
            img, sk = img[:, ::-1], sk[:, ::-1]
        xs.append(img)
        ys.append(sk)
    return _to_input(np.ascontiguousarray(xs)), _to_target(np.ascontiguousarray(ys))


def weighted_l1(output: torch.Tensor, target: torch.Tensor, stroke_weight: float) -> torch.Tensor:
    """Mean |output - target| with the teacher's stroke pixels weighted 1 + stroke_weight."""
    weight = 1.0 + stroke_weight * (target < (STROKE / 127.5 - 1.0)).float()
    return (weight * (output.float() - target).abs()).sum() / weight.sum()


def lr_at(step: int, cfg: DistillConfig) -> float:
    """Constant for the first half, then linear to zero (pix2pix's schedule)."""
    half = cfg.steps // 2
    return cfg.lr if step < half else cfg.lr * (cfg.steps - step) / max(cfg.steps - half, 1)


def distill(cfg: DistillConfig, progress: bool = False) -> DistillResult:
    """Label, train, score; writes the student and its reports into ``cfg.out``."""
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    teacher = Translator.load(cfg.teacher, precision=cfg.precision, num_threads=cfg.threads)
    frames = label_frames(cfg, teacher, progress)
    train, held = split(frames.names, cfg.heldout_fraction)
    arch, ngf = parse_student(cfg.student)
    gen = GeneratorConfig(arch, ngf, cfg.norm, 3, teacher.checkpoint.generator.output_nc)
    if arch.startswith("unet") and (cfg.crop or teacher.load_size) % 2**gen.num_downs:
        raise ConfigError(f"--student {cfg.student}: crop and load size must be multiples of "
                          f"{2**gen.num_downs}")  # fmt: skip
    autocast = resolve_training_precision(_training_twin(cfg.precision), "cpu")
    header = {
        "config": cfg.to_json(), "student": gen.to_dict(), "sketchify": __version__,
        "teacher": {"path": str(cfg.teacher), "sha256": teacher.sha256,
                    "generator": teacher.checkpoint.generator.to_dict()},
        "precision": {"labels": teacher.precision, "training": autocast},
        "frames": {"train": len(train), "heldout": len(held)},
    }  # fmt: skip
    torch.manual_seed(cfg.seed)
    net = build_generator(gen)
    rows, losses = _train(cfg, net, gen, teacher, frames, train, held, autocast, progress)
    student_path = _save(out, net, gen, teacher, cfg, steps=cfg.steps)
    student = Translator.load(student_path, precision=teacher.precision, num_threads=cfg.threads)
    final = _final(teacher, student, frames, held)
    write_reports(out, header, rows, final, losses, frames, held, student)
    return DistillResult(student_path, rows, final)


def _training_twin(precision: str) -> str:
    """The translator precision's training counterpart: fast is fp32 arithmetic."""
    return "fp32" if precision == "fast" else precision


def _train(cfg: DistillConfig, net: nn.Module, gen: GeneratorConfig, teacher: Translator,
           frames: Frames, train: np.ndarray, held: np.ndarray, autocast: str,
           progress: bool) -> tuple[list[dict[str, Any]], np.ndarray]:  # fmt: skip
    rng = np.random.default_rng(cfg.seed)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, betas=(0.5, 0.999))
    dtype = torch.bfloat16 if autocast == "bf16" else None
    losses = np.zeros(cfg.steps, np.float32)
    rows = [_evaluate(0, net, gen, teacher, frames, held, losses[:0], 0.0)]
    t0 = time.perf_counter()
    with _bar(progress, cfg.steps, "distill: student", "step") as bar:
        for step in range(cfg.steps):
            _step(cfg, net, opt, frames, train, rng, dtype, losses, step)
            bar.update(1)
            done = step + 1
            if done % 20 == 0 or done == cfg.steps:
                bar.set_postfix(loss=f"{losses[max(0, done - 20):done].mean():.4f}")
            if done % cfg.eval_every == 0 or done == cfg.steps:
                since = losses[rows[-1]["step"] : done]
                rows.append(_evaluate(done, net, gen, teacher, frames, held, since,
                                      time.perf_counter() - t0))  # fmt: skip
                if progress:
                    bar.write(f"distill: step {done} loss {rows[-1]['loss']:.4f} "
                              f"held-out F {rows[-1]['heldout_fscore']:.3f}")
    return rows, losses


def _step(cfg: DistillConfig, net: nn.Module, opt: torch.optim.Optimizer, frames: Frames,
          train: np.ndarray, rng: np.random.Generator, dtype: torch.dtype | None,
          losses: np.ndarray, step: int) -> None:  # fmt: skip
    """One optimizer step on a fresh batch of crops; its loss goes into ``losses[step]``."""
    for group in opt.param_groups:
        group["lr"] = lr_at(step, cfg)
    x, y = sample_batch(frames, train, cfg, rng)
    net.train()
    with torch.autocast("cpu", dtype or torch.bfloat16, enabled=dtype is not None):
        output = net(x)
    loss = weighted_l1(output, y, cfg.stroke_weight)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    losses[step] = float(loss.detach())


def _evaluate(step: int, net: nn.Module, gen: GeneratorConfig, teacher: Translator,
              frames: Frames, held: np.ndarray, since: np.ndarray,
              seconds: float) -> dict[str, Any]:  # fmt: skip
    """Held-out scores of the student as inference runs it (per-image norms, teacher's precision)."""
    ckpt = _in_memory(net, gen, teacher)
    student = Translator(ckpt, precision=teacher.precision, num_threads=teacher.threads)
    outputs = _sketch(student, frames.images[held])
    return {
        "step": step,
        "loss": float(since.mean()) if len(since) else None,
        "heldout_fscore": _mean_fscore(outputs, frames.sketches[held]),
        "heldout_gray_diff": float(np.abs(outputs.astype(np.int16) - frames.sketches[held]).mean()),
        "seconds": round(seconds, 3),
    }


def _in_memory(net: nn.Module, gen: GeneratorConfig, teacher: Translator):
    from sketchify.translate.checkpoints import TranslatorCheckpoint

    state = {k: v.detach().clone() for k, v in net.state_dict().items()}
    return TranslatorCheckpoint("(student in training)", "", gen, teacher.checkpoint.preprocess,
                                {}, state)  # fmt: skip


def _sketch(translator: Translator, images: np.ndarray) -> np.ndarray:
    step = translator.batch_size
    return np.concatenate([
        translator.forward_uint8(images[k : k + step]) for k in range(0, len(images), step)
    ])  # fmt: skip


def _mean_fscore(outputs: np.ndarray, references: np.ndarray) -> float:
    return float(np.mean([fscore(o, r) for o, r in zip(outputs, references, strict=True)]))


def _save(out: Path, net: nn.Module, gen: GeneratorConfig, teacher: Translator,
          cfg: DistillConfig, steps: int) -> Path:  # fmt: skip
    settings = {k: v for k, v in cfg.to_json().items() if k != "out"}  # same run, same bytes
    training = {"distill": settings, "teacher_sha256": teacher.sha256, "steps": steps,
                "sketchify": __version__}  # fmt: skip
    preprocess = PreprocessConfig(**dataclasses.asdict(teacher.checkpoint.preprocess))
    return save_translator(out / "student.safetensors", net, gen, preprocess=preprocess,
                           training=training)  # fmt: skip


# ------------------------------------------------------------------------------ scoring


def _final(teacher: Translator, student: Translator, frames: Frames,
           held: np.ndarray) -> dict[str, Any]:  # fmt: skip
    """Held-out agreement of the saved student, and teacher vs student speed side by side."""
    images = frames.images[held]
    outputs = _sketch(student, images)
    t_teacher, t_student = _time(teacher, images), _time(student, images)
    return {
        "final": True,
        "heldout_fscore": _mean_fscore(outputs, frames.sketches[held]),
        "heldout_gray_diff": float(np.abs(outputs.astype(np.int16) - frames.sketches[held]).mean()),
        "teacher_ms_per_image": round(1e3 * t_teacher / len(images), 2),
        "student_ms_per_image": round(1e3 * t_student / len(images), 2),
        "speedup": round(t_teacher / t_student, 3),
        "precision": student.precision,
        "timed_images": len(images),
    }


def _time(translator: Translator, images: np.ndarray, min_seconds: float = 0.5) -> float:
    """Seconds per pass over ``images`` at load size (warmed up; repeated for ``min_seconds``)."""
    translator.forward_uint8(images[:1])
    reps, t0 = 0, time.perf_counter()
    while reps < 1 or time.perf_counter() - t0 < min_seconds:
        _sketch(translator, images)
        reps += 1
    return (time.perf_counter() - t0) / reps


# ------------------------------------------------------------------------------ reports


def write_reports(out: Path, header: dict[str, Any], rows: list[dict[str, Any]],
                  final: dict[str, Any], losses: np.ndarray, frames: Frames, held: np.ndarray,
                  student: Translator) -> None:  # fmt: skip
    lines = [header, *rows, final]
    text = "".join(json.dumps(r, sort_keys=True) + "\n" for r in lines)
    atomic_write_bytes(out / "metrics.jsonl", text.encode())
    _png(out / "loss_curve.png", loss_curve(losses, rows))
    pick = held[: max(1, min(len(held), int(header["config"]["samples"])))]
    _png(out / "samples.png", sample_grid(frames.images[pick], frames.sketches[pick],
                                          _sketch(student, frames.images[pick])))  # fmt: skip


def loss_curve(losses: np.ndarray, rows: Sequence[dict[str, Any]]) -> np.ndarray:
    """Two panels: training loss per step (raw and moving average), held-out F per evaluation."""
    w, h = 480, 300
    canvas = np.full((h, 2 * w, 3), 255, np.uint8)
    steps = np.arange(1, len(losses) + 1, dtype=np.float64)
    panel(canvas[:, :w], "weighted L1 to the teacher", steps, losses.astype(np.float64), True)
    xs = np.array([r["step"] for r in rows], np.float64)
    ys = np.array([r["heldout_fscore"] for r in rows], np.float64)
    panel(canvas[:, w:], "held-out F-score vs teacher", xs, ys, False)
    return canvas


def sample_grid(images: np.ndarray, teacher: np.ndarray, student: np.ndarray) -> np.ndarray:
    """input | teacher | student per row, cells at least 128 px, gray gaps (BGR)."""
    size = images.shape[1]
    cell, gap = size * max(1, math.ceil(128 / size)), 4
    grid = np.full((len(images) * (cell + gap) + gap, 3 * (cell + gap) + gap, 3), 160, np.uint8)
    for r, cells in enumerate(zip(images, teacher, student, strict=True)):
        for c, img in enumerate(cells):
            rgb = img if img.ndim == 3 else np.repeat(img[:, :, None], 3, axis=2)
            y, x = gap + r * (cell + gap), gap + c * (cell + gap)
            grid[y : y + cell, x : x + cell] = cv2.resize(
                rgb, (cell, cell), interpolation=cv2.INTER_NEAREST
            )
    return cv2.cvtColor(grid, cv2.COLOR_RGB2BGR)


def _png(path: Path, bgr: np.ndarray) -> None:
    write_png(path, bgr, rgb=False)
