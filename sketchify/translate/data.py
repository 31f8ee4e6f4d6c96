"""Paired image/sketch data for fine-tuning the translator (``sketchify finetune-gan``).

Two folder layouts, each pairing one image with one or more reference sketches:

- robot layout: ``DIR/images/<name>.png|jpg`` and ``DIR/sketches/<name>.png`` or
  ``DIR/sketches/<name>_NN.png`` (several sketches of one image; .jpg sketches are read too);
- Contour Drawing Dataset layout (what PhotoSketch trains on): ``DIR/image/<name>.jpg`` and
  ``DIR/sketch-rendered/width-5/<name>_NN.png`` (``DIR/sketch/`` is accepted too); its ``list/``
  files are not needed: the held-out split is made here.

Several folders mix with weights (``--data DIR[:WEIGHT]``): a folder's weight multiplies the chance
of drawing each of its pairs, so weight 1 everywhere samples all pairs uniformly.

Every pair is decoded and resized to ``load_size`` once, up front (a bad file fails before training
starts, naming the file). Each training sample then gets one affine warp, the same for the image and
all its sketches (rotation with the zoom that hides the corners, random crop to ``fine_size``,
horizontal flip) and a colour jitter of the image only; every random draw comes from
(seed, step, slot in the batch), so a batch is a pure function of the step and resume is exact.
The held-out split is a hash of the pair's name: stable when other pairs are added or removed.
"""

from __future__ import annotations

import hashlib
import logging
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from sketchify.errors import located
from sketchify.translate.errors import TranslatorError

log = logging.getLogger("sketchify")

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
SKETCH_SUFFIXES = (".png", ".jpg", ".jpeg")
# where the Contour Drawing Dataset layout keeps its sketches, in order of preference
CDD_SKETCH_DIRS = ("sketch-rendered/width-5", "sketch-rendered", "sketch")
_NUMBERED = re.compile(r"^(?P<stem>.+)_(?P<index>\d+)$")


class PairedDataError(TranslatorError):
    """A paired data folder that cannot be used: missing layout, no pairs, an unreadable file."""


@dataclass(frozen=True)
class DataSource:
    """One ``--data DIR[:WEIGHT]`` argument."""

    path: Path
    weight: float = 1.0

    def __post_init__(self) -> None:
        if not (self.weight > 0 and math.isfinite(self.weight)):
            raise PairedDataError(f"{self.path}: data weight must be a positive number, not {self.weight!r}")

    @classmethod
    def parse(cls, text: str) -> DataSource:
        """``DIR`` or ``DIR:WEIGHT`` (a trailing ``:number`` is a weight, anything else is a path)."""
        head, sep, tail = text.rpartition(":")
        if sep and head:
            try:
                return cls(Path(head), float(tail))
            except ValueError:
                pass
        return cls(Path(text), 1.0)

    def to_json(self) -> dict:
        return {"path": str(self.path), "weight": self.weight}


@dataclass(frozen=True)
class Pair:
    """An image and its reference sketches (at least one), found in a data folder."""

    name: str
    image: Path
    sketches: tuple[Path, ...]
    source: int = 0  # index of the DataSource it came from


@dataclass(frozen=True)
class AugmentConfig:
    """Training-time augmentation (PhotoSketch's ``--crop --rotate --color_jitter``)."""

    load_size: int = 286
    fine_size: int = 256
    crop_rotate_prob: float = 0.8  # PhotoSketch leaves 20% of samples un-cropped, un-rotated
    max_rotate_deg: float = 15.0
    flip: bool = True
    color_jitter: float = 0.02  # PhotoSketch's jitter amount for brightness/contrast/saturation/hue

    def __post_init__(self) -> None:
        if self.fine_size < 16 or self.load_size < self.fine_size:
            raise ValueError(
                f"need 16 <= fine_size <= load_size, got fine_size {self.fine_size}, "
                f"load_size {self.load_size}"
            )
        if not 0 <= self.max_rotate_deg <= 45:
            raise ValueError(f"max_rotate_deg must be in [0, 45], not {self.max_rotate_deg}")
        if not 0 <= self.color_jitter < 1:
            raise ValueError(f"color_jitter must be in [0, 1), not {self.color_jitter}")


@dataclass
class Batch:
    """Tensors in [-1, 1]: ``image`` (B, 3, S, S), ``refs`` (B, L, S, S), ``ref_mask`` (B, L)."""

    image: torch.Tensor
    refs: torch.Tensor
    ref_mask: torch.Tensor
    names: list[str] = field(default_factory=list)


# ---------------------------------------------------------------------------------------------
# finding pairs


def find_pairs(source: DataSource | Path, source_index: int = 0) -> tuple[str, list[Pair]]:
    """(layout name, pairs sorted by name) of one data folder; PairedDataError when there are none."""
    root = source.path if isinstance(source, DataSource) else Path(source)
    if not root.is_dir():
        raise PairedDataError(located(root, "not a directory"))
    if (root / "images").is_dir() and (root / "sketches").is_dir():
        layout, image_dir, sketch_dir = "robot", root / "images", root / "sketches"
    elif (root / "image").is_dir():
        layout, image_dir = "contour-drawing", root / "image"
        sketch_dir = next((root / d for d in CDD_SKETCH_DIRS if _has_files(root / d)), None)
        if sketch_dir is None:
            raise PairedDataError(located(root, "has image/ but no sketch-rendered/width-5/ or sketch/ of PNGs"))
    else:
        raise PairedDataError(
            located(root, "expected images/ + sketches/ (robot layout) or image/ + "
                    "sketch-rendered/width-5/ (Contour Drawing Dataset layout)")
        )
    pairs = _match(image_dir, sketch_dir, source_index)
    if not pairs:
        raise PairedDataError(located(root, f"no image in {image_dir.name}/ has a sketch in {sketch_dir}/"))
    return layout, pairs


def _has_files(folder: Path) -> bool:
    return folder.is_dir() and any(p.suffix.lower() in SKETCH_SUFFIXES for p in folder.iterdir())


def _files(folder: Path, suffixes: Sequence[str]) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in suffixes)


def _match(image_dir: Path, sketch_dir: Path, source_index: int) -> list[Pair]:
    images: dict[str, Path] = {}
    for path in _files(image_dir, IMAGE_SUFFIXES):
        if path.stem in images:
            raise PairedDataError(located(path, f"two images named {path.stem!r} ({images[path.stem].name})"))
        images[path.stem] = path
    sketches: dict[str, list[Path]] = {name: [] for name in images}
    orphans = 0
    for path in _files(sketch_dir, SKETCH_SUFFIXES):
        owner = _sketch_owner(path.stem, images)
        if owner is None:
            orphans += 1
        else:
            sketches[owner].append(path)
    lonely = [name for name, found in sketches.items() if not found]
    if orphans or lonely:
        log.warning(
            "%s: %d sketch(es) without an image, %d image(s) without a sketch (skipped)",
            sketch_dir.parent, orphans, len(lonely),
        )
    return [
        Pair(name, images[name], tuple(found), source_index)
        for name, found in sorted(sketches.items())
        if found
    ]


def _sketch_owner(stem: str, images: dict[str, Path]) -> str | None:
    """The image a sketch belongs to: ``<name>`` exactly, else ``<name>_NN``."""
    if stem in images:
        return stem
    numbered = _NUMBERED.match(stem)
    if numbered and numbered["stem"] in images:
        return numbered["stem"]
    return None


def heldout_score(name: str) -> float:
    """A stable number in [0, 1) from the pair's name: the split never depends on other pairs."""
    digest = hashlib.sha256(name.encode("utf-8")).digest()
    return int.from_bytes(digest[:8], "big") / 2.0**64


def split_heldout(
    pairs: Sequence[Pair], fraction: float, max_scored: int | None = None
) -> tuple[list[Pair], list[Pair]]:
    """(train, held-out): names whose hash falls below ``fraction``.

    A folder with at least two pairs always gives at least one to the held-out split (its
    lowest-hash name). Of the held-out pairs, the ``max_scored`` lowest-hash ones are returned
    to be scored; the rest are still kept out of training.
    """
    if fraction <= 0:
        return list(pairs), []
    by_source: dict[int, list[Pair]] = {}
    for pair in pairs:
        by_source.setdefault(pair.source, []).append(pair)
    train: list[Pair] = []
    held: list[Pair] = []
    for group in by_source.values():
        ranked = sorted(group, key=lambda p: (heldout_score(p.name), p.name))
        n_held = sum(heldout_score(p.name) < fraction for p in ranked)
        # at least one held out, at least one kept, when the folder has two or more
        n_held = min(max(n_held, 1), len(ranked) - 1) if len(ranked) >= 2 else 0
        held += ranked[:n_held]
        train += ranked[n_held:]
    held.sort(key=lambda p: (heldout_score(p.name), p.name))
    if max_scored is not None:
        held = held[:max_scored]
    train.sort(key=lambda p: (p.source, p.name))
    return train, held


# ---------------------------------------------------------------------------------------------
# decoding


def read_rgb(path: Path) -> np.ndarray:
    """uint8 (H, W, 3) RGB of an image file."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise PairedDataError(located(path, "cannot be read as an image"))
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def read_sketch(path: Path) -> np.ndarray:
    """uint8 (H, W) gray sketch; a transparent background (RGBA drawings) becomes white."""
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise PairedDataError(located(path, "cannot be read as an image"))
    if raw.dtype == np.uint16:
        raw = (raw >> 8).astype(np.uint8)
    if raw.ndim == 2:
        return raw
    if raw.shape[2] == 4:
        alpha = raw[:, :, 3:4].astype(np.float32) / 255.0
        rgb = raw[:, :, :3].astype(np.float32) * alpha + 255.0 * (1.0 - alpha)
        raw = np.clip(rgb + 0.5, 0, 255).astype(np.uint8)
    return cv2.cvtColor(raw, cv2.COLOR_BGR2GRAY)


def _square(pixels: np.ndarray, size: int) -> np.ndarray:
    if pixels.shape[0] == size and pixels.shape[1] == size:
        return pixels
    out = cv2.resize(pixels, (size, size), interpolation=cv2.INTER_CUBIC)
    return out


@dataclass(frozen=True)
class DecodedPair:
    """A pair decoded and resized: ``image`` uint8 (S, S, 3), ``sketches`` uint8 (L, S, S)."""

    name: str
    image: np.ndarray
    sketches: np.ndarray


def decode_pair(pair: Pair, size: int) -> DecodedPair:
    image = _square(read_rgb(pair.image), size)
    sketches = np.stack([_square(read_sketch(p), size) for p in pair.sketches])
    return DecodedPair(pair.name, image, sketches)


# ---------------------------------------------------------------------------------------------
# augmentation


def augment_matrix(rng: np.random.Generator, cfg: AugmentConfig) -> np.ndarray:
    """A 2x3 affine map from the ``load_size`` square to the ``fine_size`` training crop."""
    load, fine = cfg.load_size, cfg.fine_size
    if rng.random() < cfg.crop_rotate_prob:
        angle = float(rng.uniform(-cfg.max_rotate_deg, cfg.max_rotate_deg))
        rad = math.radians(angle)
        zoom = abs(math.cos(rad)) + abs(math.sin(rad))  # the rotated square still fills the frame
        centre = ((load - 1) / 2.0, (load - 1) / 2.0)
        rotate = np.vstack([cv2.getRotationMatrix2D(centre, angle, zoom), [0, 0, 1]])
        ox, oy = rng.integers(0, load - fine + 1, size=2)
        crop = np.array([[1, 0, -ox], [0, 1, -oy], [0, 0, 1]], dtype=np.float64)
        matrix = crop @ rotate
    else:
        scale = fine / load  # pixel centres stay aligned: x' = (x + 0.5) * scale - 0.5
        matrix = np.array([[scale, 0, 0.5 * scale - 0.5], [0, scale, 0.5 * scale - 0.5], [0, 0, 1]])
    if cfg.flip and rng.random() < 0.5:
        matrix = np.array([[-1, 0, fine - 1], [0, 1, 0], [0, 0, 1]], dtype=np.float64) @ matrix
    return matrix[:2]


def warp(pixels: np.ndarray, matrix: np.ndarray, size: int) -> np.ndarray:
    """Apply one augmentation map (the same for an image and its sketches)."""
    return cv2.warpAffine(
        pixels, matrix, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101
    )


def color_jitter(rgb: np.ndarray, rng: np.random.Generator, amount: float) -> np.ndarray:
    """Brightness, contrast, saturation and hue each moved by up to ``amount``; image only."""
    if amount <= 0:
        return rgb
    bright, contrast, satur = (float(v) for v in rng.uniform(1 - amount, 1 + amount, size=3))
    hue = float(rng.uniform(-amount, amount))
    x = rgb.astype(np.float32) / 255.0 * bright
    gray = x @ np.array([0.299, 0.587, 0.114], dtype=np.float32)  # (H, W)
    x = (x - gray.mean()) * contrast + gray.mean()
    x = (x - gray[..., None]) * satur + gray[..., None]
    hsv = cv2.cvtColor(np.clip(x, 0, 1).astype(np.float32), cv2.COLOR_RGB2HSV)  # float32: H in degrees
    hsv[..., 0] = np.mod(hsv[..., 0] + hue * 360.0, 360.0)
    x = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    return np.clip(x * 255.0 + 0.5, 0, 255).astype(np.uint8)


# ---------------------------------------------------------------------------------------------
# batches


def to_batch(samples: Sequence[DecodedPair]) -> Batch:
    """Stack decoded pairs (one size) into [-1, 1] tensors, padding the reference axis."""
    n_refs = max(len(s.sketches) for s in samples)
    size = samples[0].image.shape[0]
    image = np.stack([s.image for s in samples])  # (B, S, S, 3)
    refs = np.full((len(samples), n_refs, size, size), 255, dtype=np.uint8)
    mask = np.zeros((len(samples), n_refs), dtype=bool)
    for i, s in enumerate(samples):
        refs[i, : len(s.sketches)] = s.sketches
        mask[i, : len(s.sketches)] = True
    image_t = torch.from_numpy(image).permute(0, 3, 1, 2).float() / 127.5 - 1.0  # (B, 3, S, S)
    refs_t = torch.from_numpy(refs).float() / 127.5 - 1.0  # (B, L, S, S)
    return Batch(image_t, refs_t, torch.from_numpy(mask), [s.name for s in samples])


class PairedTrainingSet:
    """Training pairs at ``load_size``, drawn with replacement by weight, augmented per step."""

    def __init__(self, pairs: Sequence[Pair], weights: Sequence[float], cfg: AugmentConfig,
                 progress: bool = False):
        if not pairs:
            raise PairedDataError("no training pairs left after the held-out split")
        self.cfg = cfg
        self.pairs = list(pairs)
        self.decoded = [decode_pair(p, cfg.load_size) for p in _progress(self.pairs, progress, "load train")]
        w = np.array([weights[p.source] for p in self.pairs], dtype=np.float64)
        self.probs = w / w.sum()

    def __len__(self) -> int:
        return len(self.pairs)

    def batch(self, seed: int, step: int, batch_size: int) -> Batch:
        """The augmented batch of training step ``step``: a function of (seed, step) alone."""
        picks = np.random.default_rng([seed, step, 0]).choice(len(self.pairs), batch_size, p=self.probs)
        return to_batch([self.sample(int(i), seed, step, slot) for slot, i in enumerate(picks)])

    def sample(self, index: int, seed: int, step: int, slot: int) -> DecodedPair:
        rng = np.random.default_rng([seed, step, 1, slot])
        src = self.decoded[index]
        matrix = augment_matrix(rng, self.cfg)
        size = self.cfg.fine_size
        image = color_jitter(warp(src.image, matrix, size), rng, self.cfg.color_jitter)
        sketches = np.stack([warp(s, matrix, size) for s in src.sketches])
        return DecodedPair(src.name, image, sketches)


def load_heldout(pairs: Sequence[Pair], size: int, progress: bool = False) -> list[DecodedPair]:
    """Held-out pairs resized straight to ``size`` (no augmentation), as inference sees them."""
    return [decode_pair(p, size) for p in _progress(pairs, progress, "load held-out")]


def _progress(items: Sequence, enabled: bool, desc: str):
    if not enabled or len(items) < 50:
        return items
    from sketchify.progress import bar

    return bar(len(items), desc, "pair", iterable=items, leave=False)
