"""Procedural textures for domain randomisation of T's training images (numpy and OpenCV only).

T learns to draw object outlines from pairs whose sketches come from a label map (the
simulator's segmentation buffer, a shape's mask). Rendered flat, every region is one colour and
every colour change is an outline, so T learns "draw where the colour jumps": on a real photo,
wood grain, tiles, shadows and clutter all jump, and it draws blobs. Retextured regions break
that: texture edges are inside a region and are never in the sketch.

Kinds: smooth noise (1-3 colours), wood-like grain, tiles with grout, speckle (granite, carpet),
stripes, and a flat colour with a gradient. Every draw comes from the generator passed in.
"""

from __future__ import annotations

import cv2
import numpy as np

KINDS = ("noise", "grain", "tiles", "speckle", "stripes", "flat")


def texture(rng: np.random.Generator, h: int, w: int, kind: str | None = None) -> np.ndarray:
    """float32 (h, w, 3) RGB in [0, 1]."""
    kind = kind or KINDS[int(rng.integers(len(KINDS)))]
    palette = _palette(rng, 3)
    if kind == "noise":
        t = _value_noise(rng, h, w, cells=int(rng.integers(2, 12)))
        out = _ramp(palette, t)
    elif kind == "grain":
        warp = _value_noise(rng, h, w, cells=int(rng.integers(2, 6))) * rng.uniform(4, 14)
        axis = np.arange(w if rng.random() < 0.5 else h, dtype=np.float32)
        freq = rng.uniform(0.08, 0.5)
        lines = axis[None, :] if axis.size == w else axis[:, None]
        t = 0.5 + 0.5 * np.sin((lines + warp * 6) * freq)
        out = _ramp(palette[:2], t ** rng.uniform(0.5, 2.0))
    elif kind == "tiles":
        size = int(rng.integers(max(4, min(h, w) // 16), max(6, min(h, w) // 3)))
        yy, xx = np.mgrid[0:h, 0:w]
        cell = ((yy // size) + (xx // size)) % 2 if rng.random() < 0.5 else (yy // size) * 7 + xx // size
        shade = (np.sin(cell * 12.9898) * 43758.5453) % 1.0  # a fixed hash per tile
        out = _ramp(palette[:2], (shade * rng.uniform(0.2, 1.0)).astype(np.float32))
        grout = ((yy % size) < 1 + size // 12) | ((xx % size) < 1 + size // 12)
        out[grout] = palette[2]
    elif kind == "speckle":
        t = rng.random((h, w)).astype(np.float32)
        t = cv2.GaussianBlur(t, (0, 0), rng.uniform(0.5, 1.5))
        out = _ramp(palette, np.clip((t - t.mean()) * 4 + 0.5, 0, 1))
    elif kind == "stripes":
        angle = rng.uniform(0, np.pi)
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        period = rng.uniform(4, max(5.0, min(h, w) / 4))
        t = ((xx * np.cos(angle) + yy * np.sin(angle)) / period) % 1.0 < rng.uniform(0.2, 0.8)
        out = _ramp(palette[:2], t.astype(np.float32))
    elif kind == "flat":
        yy = np.linspace(0, 1, h, dtype=np.float32)[:, None] * np.ones((1, w), np.float32)
        out = _ramp(palette[:2], yy * rng.uniform(0, 0.4))
    else:
        raise ValueError(f"unknown texture kind {kind!r} (known: {', '.join(KINDS)})")
    return np.clip(out, 0, 1).astype(np.float32)


def retexture(
    rgb: np.ndarray, labels: np.ndarray, values: list[int], rng: np.random.Generator, keep: float = 0.2,
    blend: tuple[float, float] = (0.5, 1.0),
) -> np.ndarray:
    """``rgb`` (uint8 (H, W, 3)) with each region ``labels == v`` (v in ``values``) painted with
    a texture, modulated by the region's own shading (so lighting and shadows stay), and mixed
    with its own colour at a weight drawn from ``blend`` (so neighbouring regions keep some of
    the contrast that makes them visible); a region is left as it was with probability
    ``keep``."""
    out = rgb.astype(np.float32) / 255.0
    h, w = labels.shape
    gray = out.mean(axis=2)
    for v in values:
        mask = labels == v
        if not mask.any() or rng.random() < keep:
            continue
        shading = gray[mask] / max(1e-3, float(gray[mask].mean()))
        tex = texture(rng, h, w)[mask] * np.clip(shading, 0.3, 1.6)[:, None]
        a = float(rng.uniform(*blend))
        out[mask] = a * tex + (1 - a) * out[mask]
    return (np.clip(out, 0, 1) * 255 + 0.5).astype(np.uint8)


def photometric(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Camera and light changes on a whole image: exposure, contrast, white balance, gamma, a
    little blur and sensor noise."""
    x = rgb.astype(np.float32) / 255.0
    x = x * rng.uniform(0.7, 1.3) + rng.uniform(-0.1, 0.1)  # exposure, offset
    x = (x - 0.5) * rng.uniform(0.7, 1.3) + 0.5  # contrast
    x = x * rng.uniform(0.85, 1.15, size=3)[None, None, :]  # white balance
    x = np.clip(x, 0, 1) ** rng.uniform(0.7, 1.4)
    if rng.random() < 0.5:
        x = cv2.GaussianBlur(x, (0, 0), rng.uniform(0.3, 1.0))
    x = x + rng.normal(0, rng.uniform(0, 0.03), x.shape).astype(np.float32)
    return (np.clip(x, 0, 1) * 255 + 0.5).astype(np.uint8)


def _palette(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` related colours: a base hue and brightness, varied."""
    base = rng.uniform(0.1, 0.9, size=3)
    return np.clip(base[None, :] + rng.normal(0, rng.uniform(0.05, 0.35), size=(n, 3)), 0, 1).astype(np.float32)


def _ramp(palette: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Colours along ``palette`` at positions ``t`` in [0, 1] (piecewise linear)."""
    k = len(palette) - 1
    if k == 0:
        return np.broadcast_to(palette[0], (*t.shape, 3)).copy()
    s = np.clip(t, 0, 1) * k
    i = np.minimum(s.astype(np.int32), k - 1)
    f = (s - i)[..., None]
    return palette[i] * (1 - f) + palette[i + 1] * f


def _value_noise(rng: np.random.Generator, h: int, w: int, cells: int) -> np.ndarray:
    """Smooth noise in [0, 1]: a coarse random grid, upsampled bicubically, with one octave more."""
    out = np.zeros((h, w), np.float32)
    for octave, weight in ((cells, 0.7), (cells * 3, 0.3)):
        grid = rng.random((octave + 1, octave + 1)).astype(np.float32)
        out += weight * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
    lo, hi = float(out.min()), float(out.max())
    return (out - lo) / max(1e-6, hi - lo)
