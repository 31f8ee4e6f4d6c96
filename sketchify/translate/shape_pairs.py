"""Synthetic image/sketch pairs: filled coloured shapes and their contour drawings.

A stand-in for hand-drawn data when there is none yet (tests, the bundled default translator, a
smoke run of ``finetune-gan``): each image is a few overlapping filled shapes on a shaded
background; its sketches are the visible outlines, black on white, at a few stroke widths (as
several annotators would draw the same scene). Outlines come from a label map, so a shape hidden
behind another has no outline there. Same seed -> same pixels.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from sketchify.io import write_png

SHAPES = ("circle", "ellipse", "rectangle", "triangle", "polygon")


@dataclass(frozen=True)
class ShapePair:
    """``image`` uint8 (S, S, 3) RGB, ``sketches`` uint8 (L, S, S) gray, strokes black."""

    image: np.ndarray
    sketches: np.ndarray


def draw_shape_pair(
    rng: np.random.Generator, size: int = 64, stroke_widths: Sequence[int] = (1, 2), max_shapes: int = 4,
    textured: bool = False,
) -> ShapePair:
    """One image and one sketch per stroke width. ``textured``: the background and every shape
    painted with a procedural texture (``sketchify.textures``) instead of flat colours, whose
    edges are not outlines, and the picture's light varied."""
    labels = np.zeros((size, size), np.int32)  # 0 = background, k = k-th shape drawn
    image = _background(rng, size)
    for k in range(1, int(rng.integers(1, max_shapes + 1)) + 1):
        mask = np.zeros((size, size), np.uint8)
        _draw_shape(mask, rng, size)
        colour = rng.integers(0, 256, size=3)
        image[mask > 0] = colour
        labels[mask > 0] = k
    if textured:
        from sketchify.textures import photometric, retexture

        image = photometric(retexture(image, labels, np.unique(labels).tolist(), rng, keep=0.1), rng)
    noise = rng.normal(0, 4, image.shape)  # a little sensor noise: outlines are not pixel jumps
    image = np.clip(image.astype(np.float64) + noise, 0, 255).astype(np.uint8)
    edges = _label_edges(labels)
    sketches = np.stack([_stroke(edges, w) for w in stroke_widths])
    return ShapePair(image, sketches)


def _background(rng: np.random.Generator, size: int) -> np.ndarray:
    """A smooth two-colour gradient, so the background is not one flat value."""
    a, b = rng.integers(0, 256, size=(2, 3)).astype(np.float64)
    t = np.linspace(0.0, 1.0, size)[None, :, None] if rng.random() < 0.5 else np.linspace(0.0, 1.0, size)[:, None, None]
    grad = a + (b - a) * t * 0.5  # (S, 1, 3) or (1, S, 3)
    return np.broadcast_to(grad, (size, size, 3)).astype(np.uint8).copy()


def _draw_shape(mask: np.ndarray, rng: np.random.Generator, size: int) -> None:
    kind = SHAPES[int(rng.integers(len(SHAPES)))]
    cx, cy = rng.integers(size // 6, size - size // 6, size=2)
    r = int(rng.integers(max(3, size // 10), max(4, size // 4)))
    if kind == "circle":
        cv2.circle(mask, (int(cx), int(cy)), r, 255, -1)
    elif kind == "ellipse":
        axes = (r, max(2, int(r * rng.uniform(0.4, 0.9))))
        cv2.ellipse(mask, (int(cx), int(cy)), axes, float(rng.uniform(0, 180)), 0, 360, 255, -1)
    elif kind == "rectangle":
        w, h = rng.integers(max(3, size // 10), max(4, size // 3), size=2)
        cv2.rectangle(mask, (int(cx - w // 2), int(cy - h // 2)), (int(cx + w // 2), int(cy + h // 2)), 255, -1)
    else:
        n = 3 if kind == "triangle" else int(rng.integers(4, 7))
        angles = np.sort(rng.uniform(0, 2 * np.pi, n))
        radii = rng.uniform(0.6, 1.0, n) * r
        pts = np.stack([cx + radii * np.cos(angles), cy + radii * np.sin(angles)], axis=1)
        cv2.fillPoly(mask, [pts.round().astype(np.int32)], 255)


def _label_edges(labels: np.ndarray) -> np.ndarray:
    """True where a pixel's right or lower neighbour belongs to another region."""
    edges = np.zeros(labels.shape, bool)
    dx = labels[:, 1:] != labels[:, :-1]
    dy = labels[1:, :] != labels[:-1, :]
    edges[:, 1:] |= dx
    edges[1:, :] |= dy
    return edges


def _stroke(edges: np.ndarray, width: int) -> np.ndarray:
    """Black strokes of about ``width`` pixels on white."""
    ink = edges.astype(np.uint8)
    if width > 1:
        ink = cv2.dilate(ink, np.ones((width, width), np.uint8))
    return np.where(ink > 0, 0, 255).astype(np.uint8)


def write_shape_pairs(
    out_dir: Path,
    count: int,
    size: int = 64,
    seed: int = 0,
    stroke_widths: Sequence[int] = (1, 2),
    layout: str = "robot",
    max_shapes: int = 4,
    textured: float = 0.0,
) -> list[str]:
    """Write ``count`` pairs in the robot layout (``images/``, ``sketches/<name>_NN.png``) or the
    Contour Drawing Dataset layout (``image/<name>.jpg``... as PNG, ``sketch-rendered/width-5/``).

    ``textured``: the fraction of pairs drawn textured (``draw_shape_pair``; a seeded draw).
    Returns the pair names.
    """
    if layout == "robot":
        image_dir, sketch_dir, image_ext = out_dir / "images", out_dir / "sketches", ".png"
    elif layout == "contour-drawing":
        image_dir, sketch_dir, image_ext = out_dir / "image", out_dir / "sketch-rendered" / "width-5", ".png"
    else:
        raise ValueError(f"layout must be robot or contour-drawing, not {layout!r}")
    image_dir.mkdir(parents=True, exist_ok=True)
    sketch_dir.mkdir(parents=True, exist_ok=True)
    names = []
    for i in range(count):
        tex = textured > 0 and bool(np.random.default_rng([seed, i, 1]).random() < textured)
        pair = draw_shape_pair(np.random.default_rng([seed, i]), size, stroke_widths, max_shapes, tex)
        name = f"shapes_{i:05d}"
        _write_png(image_dir / f"{name}{image_ext}", cv2.cvtColor(pair.image, cv2.COLOR_RGB2BGR))
        for k, sketch in enumerate(pair.sketches, start=1):
            _write_png(sketch_dir / f"{name}_{k:02d}.png", sketch)
        names.append(name)
    return names


def _write_png(path: Path, pixels: np.ndarray) -> None:
    write_png(path, pixels, rgb=False)  # BGR or gray, as OpenCV takes it
