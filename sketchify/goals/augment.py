"""A: the randomized augmentation that turns a hindsight goal into the goal the policy sees.

RT-Sketch (sec. 3.2 and appendix "Sketch Goal Representations") trains on four goal kinds, so the
policy learns a spectrum of specificity:

- ``line``:  T(goal), the translator's black-on-white line sketch.
- ``color``: T(goal) colourised with a blurred goal image (see :func:`colorize`).
- ``sobel``: Sobel edges of the goal, drawn dark on white like a sketch (see :func:`sobel_sketch`).
- ``image``: the goal image itself.

and then distorts it like a person's drawing would be off: stroke thickness (dilate / erode),
an affine warp (rotation, scale, shear, translation) and a perspective warp (random corner
displacement), each applied with its configured probability (``AugmentConfig``).

Every random draw comes from ``episode_rng(seed, episode_id, stream)``: a generator seeded from a
hash of the seed, the episode id and the name of the draw, so the result depends on nothing but
those, not on the number of workers or the order of work. Each distortion has its own stream, so
changing one distortion's settings does not change the others' draws, nor the kind.

``make_goal`` returns the image with ``params``, a JSON-able record of every draw;
``apply_params`` rebuilds the identical image from the record.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from sketchify.errors import SketchifyError
from sketchify.pipeline import GOAL_KINDS, AugmentConfig, GoalConfig
from sketchify.relabel.config import TRANSLATOR_KINDS

WHITE = 255
# A stroke thinner than the erosion kernel would vanish; it is kept at this fraction of its ink
# instead, so "thinner" reads as a lighter pen and a 1-px sketch never becomes blank.
THIN_STROKE_KEEP = 0.6
# Strokes of the colourised sketch: the blurred goal colour darkened to this fraction, so the
# outlines stay readable over the wash (a dark red outline around a red object).
COLOR_STROKE_SHADE = 0.55
# Sobel magnitudes are scaled by their 99th percentile, but never by less than the response of the
# 3x3 Sobel operator to a step of a quarter of the full range (4 * 255 / 4): a flat or noisy image
# then stays white instead of having its noise blown up into strokes.
SOBEL_PERCENTILE = 99.0
SOBEL_MIN_SCALE = 255.0


class AugmentError(SketchifyError):
    """Bad input to A (wrong image shape, a kind that needs a sketch without one, bad params)."""


@dataclass(frozen=True, eq=False)
class GoalSketch:
    """The goal as the policy sees it."""

    image: np.ndarray  # uint8 (H, W, 3) RGB, the goal's size
    kind: str  # "line" | "color" | "sobel" | "image"
    params: dict[str, Any]  # every draw, JSON-able; apply_params(...) rebuilds ``image``


# ---------------------------------------------------------------------------------------------
# Random draws


def episode_rng(seed: int, episode_id: str, stream: str) -> np.random.Generator:
    """A generator that depends only on (seed, episode id, stream name)."""
    digest = hashlib.sha256(f"{seed}/{episode_id}/{stream}".encode()).digest()
    words = np.frombuffer(digest, dtype="<u4").astype(np.uint64)  # 8 words, platform-independent
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(words.tolist())))


def choose_kind(seed: int, episode_id: str, mix: Mapping[str, float]) -> str:
    """The goal kind of this episode, drawn with the probabilities of ``mix``.

    ``mix`` is ``GoalConfig.mix`` (normalised); kinds are walked in the fixed order of GOAL_KINDS,
    whatever the mapping's key order.
    """
    weights = [(k, float(mix.get(k, 0.0))) for k in GOAL_KINDS]
    total = sum(w for _, w in weights)
    if total <= 0:
        raise AugmentError(f"goal mix {dict(mix)!r} has no positive weight")
    u = episode_rng(seed, episode_id, "kind").random() * total
    acc = 0.0
    for kind, w in weights:
        acc += w
        if u < acc and w > 0:
            return kind
    return next(k for k, w in reversed(weights) if w > 0)  # u at the float edge of the last bin


def needs_translator(kind: str) -> bool:
    """Whether the kind is built from T(goal)."""
    if kind not in GOAL_KINDS:
        raise AugmentError(f"unknown goal kind {kind!r} (known: {', '.join(GOAL_KINDS)})")
    return kind in TRANSLATOR_KINDS


def draw_params(seed: int, episode_id: str, kind: str, cfg: AugmentConfig) -> dict[str, Any]:
    """Every distortion draw of one episode, as the JSON-able record ``make_goal`` stores."""
    return {
        "kind": kind,
        "stroke_px": _draw_stroke(episode_rng(seed, episode_id, "stroke"), kind, cfg),
        "affine": _draw_affine(episode_rng(seed, episode_id, "affine"), cfg),
        "perspective": _draw_perspective(episode_rng(seed, episode_id, "perspective"), cfg),
    }


def _draw_stroke(rng: np.random.Generator, kind: str, cfg: AugmentConfig) -> int | None:
    # The raw image has no strokes; 0 px would be a no-op, so it is not a choice.
    choices = [k for k in range(cfg.stroke_px[0], cfg.stroke_px[1] + 1) if k != 0]
    if kind == "image" or not choices or rng.random() >= cfg.stroke_p:
        return None
    return int(choices[int(rng.integers(len(choices)))])


def _draw_affine(rng: np.random.Generator, cfg: AugmentConfig) -> dict[str, float] | None:
    if rng.random() >= cfg.affine_p:
        return None
    u = rng.uniform(-1.0, 1.0, size=4)
    return {
        "angle_deg": float(u[0] * cfg.rotation_deg),  # counter-clockwise as displayed
        "scale": float(rng.uniform(cfg.scale[0], cfg.scale[1])),
        "shear_deg": float(u[1] * cfg.shear_deg),  # horizontal shear
        "tx": float(u[2] * cfg.translate),  # fraction of the width
        "ty": float(u[3] * cfg.translate),  # fraction of the height
    }


def _draw_perspective(
    rng: np.random.Generator, cfg: AugmentConfig
) -> dict[str, list[list[float]]] | None:
    if rng.random() >= cfg.perspective_p:
        return None
    d = rng.uniform(-cfg.perspective, cfg.perspective, size=(4, 2))
    # Displacement of the corners top-left, top-right, bottom-right, bottom-left, as fractions of
    # (width, height).
    return {"corners": [[float(x), float(y)] for x, y in d]}


# ---------------------------------------------------------------------------------------------
# The four goal kinds (undistorted)


def line_sketch(sketch_gray: np.ndarray) -> np.ndarray:
    """T's sketch as a 3-channel black-on-white image."""
    return np.repeat(sketch_gray[:, :, None], 3, axis=2)


def blur_sigma(shape: tuple[int, ...], cfg: AugmentConfig) -> float:
    return max(cfg.color_blur * max(shape[0], shape[1]), 0.0)


def blurred(goal_rgb: np.ndarray, sigma: float) -> np.ndarray:
    """The goal blurred with a Gaussian of ``sigma`` px (the colour source of ``color``).

    A wide blur is done at a reduced size (sigma ~3 px there) and scaled back up: the same look at
    a fraction of the cost (a 19-px sigma on 640x480 goes from ~55 ms to ~3 ms).
    """
    if sigma <= 0:
        return goal_rgb.copy()
    h, w = goal_rgb.shape[:2]
    f = max(1, min(int(sigma // 3), h // 8, w // 8))
    if f == 1:
        return cv2.GaussianBlur(goal_rgb, (0, 0), sigmaX=sigma, borderType=cv2.BORDER_REPLICATE)
    small = cv2.resize(goal_rgb, (w // f, h // f), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigmaX=sigma / f, borderType=cv2.BORDER_REPLICATE)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def colorize(sketch_gray: np.ndarray, blur_rgb: np.ndarray, wash: float) -> np.ndarray:
    """The colourised sketch: the blurred goal superimposed on the strokes.

    How it looks: strokes take the blurred goal's colour, darkened (COLOR_STROKE_SHADE) so they read
    as outlines; the paper between them gets a light wash of the same blurred colours (``wash`` = 0:
    white paper, 1: the blurred image itself), like the colour infill of a coloured-pencil sketch.
    The stroke's ink (1 - gray / 255) mixes the two, so anti-aliased stroke edges stay smooth.
    """
    ink = 1.0 - sketch_gray.astype(np.float32)[:, :, None] / 255.0  # (H, W, 1)
    color = blur_rgb.astype(np.float32)
    paper = WHITE * (1.0 - wash) + color * wash
    out = paper * (1.0 - ink) + color * COLOR_STROKE_SHADE * ink
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def sobel_sketch(goal_rgb: np.ndarray) -> np.ndarray:
    """Sobel edge magnitude of the goal, dark on white, uint8 (H, W).

    The magnitude is taken per colour channel and the largest kept, so a red object on a brown
    table of the same brightness still has its outline. Normalisation: magnitude /
    max(99th percentile, SOBEL_MIN_SCALE), clipped to [0, 1], so the strongest 1 % of edges are
    black whatever the image's contrast, while a flat image stays white.
    """
    rgb = cv2.GaussianBlur(goal_rgb, (3, 3), 0)  # JPEG block noise would otherwise draw a grid
    gx = cv2.Sobel(rgb, cv2.CV_32F, 1, 0, ksize=3)  # (H, W, 3), |.| <= 1020
    gy = cv2.Sobel(rgb, cv2.CV_32F, 0, 1, ksize=3)
    per_channel = [cv2.magnitude(x, y) for x, y in zip(cv2.split(gx), cv2.split(gy), strict=True)]
    mag = np.maximum(np.maximum(per_channel[0], per_channel[1]), per_channel[2])  # (H, W)
    scale = max(float(np.percentile(mag, SOBEL_PERCENTILE)), SOBEL_MIN_SCALE)
    edge = np.clip(mag / scale, 0.0, 1.0)
    return np.rint(WHITE * (1.0 - edge)).astype(np.uint8)


def goal_variants(
    goal_rgb: np.ndarray,
    line_sketch_gray: np.ndarray | None,
    cfg: AugmentConfig | None = None,
) -> dict[str, np.ndarray]:
    """Every goal kind, undistorted (for preview). Without a sketch, only "sobel" and "image"."""
    goal = _check_goal(goal_rgb)
    cfg = cfg or AugmentConfig()
    out: dict[str, np.ndarray] = {}
    if line_sketch_gray is not None:
        sketch = _check_sketch(line_sketch_gray, goal.shape)
        out["line"] = line_sketch(sketch)
        out["color"] = colorize(sketch, blurred(goal, blur_sigma(goal.shape, cfg)), cfg.color_wash)
    out["sobel"] = line_sketch(sobel_sketch(goal))
    out["image"] = goal.copy()
    return out


# ---------------------------------------------------------------------------------------------
# Distortions


def stroke_thickness(gray: np.ndarray, px: int) -> np.ndarray:
    """Strokes (dark on white) made ``px`` pixels thicker (> 0) or thinner (< 0).

    Thicker strokes = erosion of the image (the dark minimum spreads); thinner = dilation, with
    strokes thinner than the kernel kept at THIN_STROKE_KEEP of their ink instead of vanishing.
    """
    if px == 0:
        return gray
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(px) + 1, 2 * abs(px) + 1))
    if px > 0:
        return cv2.erode(gray, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=WHITE)
    thinned = cv2.dilate(gray, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=WHITE)
    faint = np.rint(WHITE - (WHITE - gray.astype(np.float32)) * THIN_STROKE_KEEP).astype(np.uint8)
    return np.minimum(thinned, faint)


def warp_matrix(params: Mapping[str, Any], width: int, height: int) -> np.ndarray | None:
    """The 3x3 homography of the affine then perspective draws, or None when neither applies.

    Both warps are composed into one matrix so the image is resampled once.
    """
    affine, persp = params.get("affine"), params.get("perspective")
    if affine is None and persp is None:
        return None
    m = np.eye(3)
    if affine is not None:
        m = affine_matrix(affine, width, height)
    if persp is not None:
        m = perspective_matrix(persp, width, height) @ m
    return m


def affine_matrix(a: Mapping[str, float], width: int, height: int) -> np.ndarray:
    """3x3: about the image centre, shear, then rotate + scale, then translate."""
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    t = math.radians(a["angle_deg"])
    s = a["scale"]
    # Counter-clockwise on screen: y points down, so the matrix rotates by -t in image coordinates.
    rot = np.array([[math.cos(t), math.sin(t), 0.0], [-math.sin(t), math.cos(t), 0.0], [0, 0, 1]])
    shear = np.array([[1.0, math.tan(math.radians(a["shear_deg"])), 0.0], [0, 1, 0], [0, 0, 1]])
    scale = np.diag([s, s, 1.0])
    to_origin = np.array([[1.0, 0, -cx], [0, 1, -cy], [0, 0, 1]])
    back = np.array([[1.0, 0, cx + a["tx"] * width], [0, 1, cy + a["ty"] * height], [0, 0, 1]])
    return back @ scale @ rot @ shear @ to_origin


def perspective_matrix(p: Mapping[str, Any], width: int, height: int) -> np.ndarray:
    """3x3: the image corners moved by the drawn displacements (fractions of width, height)."""
    w, h = width - 1, height - 1
    src = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=np.float64)
    d = np.asarray(p["corners"], dtype=np.float64).reshape(4, 2) * np.array([width, height])
    dst = src + d
    return cv2.getPerspectiveTransform(src.astype(np.float32), dst.astype(np.float32))


def warp(image: np.ndarray, m: np.ndarray | None, border: str) -> np.ndarray:
    """``image`` warped by ``m``; border "white" (sketches) or "replicate" (the raw image)."""
    if m is None:
        return image
    h, w = image.shape[:2]
    if border == "white":
        value = (WHITE,) * (image.shape[2] if image.ndim == 3 else 1)
        return cv2.warpPerspective(
            image,
            m,
            (w, h),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=value,
        )
    return cv2.warpPerspective(
        image, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )


# ---------------------------------------------------------------------------------------------
# The goal's view


def view_crop(image: np.ndarray, view: tuple[float, float, float] | None, size: int = 0) -> np.ndarray:
    """The square ``view`` (x0, y0, side; fractions of the image) of ``image``, at ``size`` x
    ``size`` pixels (0: the square's own side in pixels). Relabel's goals and eval's are both cut
    with it (``[goal] view``), so a policy sees the same goal in both."""
    if view is None and size <= 0:
        return image
    h, w = image.shape[:2]
    x0, y0, side = view if view is not None else (0.0, 0.0, 1.0)
    left, top = round(x0 * w), round(y0 * h)
    right, bottom = max(left + 1, round((x0 + side) * w)), max(top + 1, round((y0 + side) * h))
    crop = image[top:bottom, left:right]
    n = size or max(crop.shape[:2])
    if crop.shape[:2] == (n, n):
        return np.ascontiguousarray(crop)
    shrink = crop.shape[0] > n or crop.shape[1] > n
    return cv2.resize(crop, (n, n), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_CUBIC)


# ---------------------------------------------------------------------------------------------
# A


def make_goal(
    goal_rgb: np.ndarray,
    line_sketch_gray: np.ndarray | None,
    seed: int,
    episode_id: str,
    goal_cfg: GoalConfig,
    augment_cfg: AugmentConfig,
) -> GoalSketch:
    """A(goal): choose the kind, draw the distortions, render. Same inputs -> same bytes."""
    kind = choose_kind(seed, episode_id, goal_cfg.mix)
    params = draw_params(seed, episode_id, kind, augment_cfg)
    image = apply_params(goal_rgb, line_sketch_gray, params, augment_cfg)
    return GoalSketch(image=image, kind=kind, params=params)


def apply_params(
    goal_rgb: np.ndarray,
    line_sketch_gray: np.ndarray | None,
    params: Mapping[str, Any],
    cfg: AugmentConfig,
) -> np.ndarray:
    """Render the goal from a ``params`` record (replay of ``make_goal``)."""
    goal = _check_goal(goal_rgb)
    kind = params.get("kind")
    if kind not in GOAL_KINDS:
        raise AugmentError(f"params: unknown goal kind {kind!r}")
    h, w = goal.shape[:2]
    m = warp_matrix(params, w, h)
    if kind == "image":
        return warp(goal, m, "replicate")
    if kind == "sobel":
        gray = sobel_sketch(goal)
    else:
        if line_sketch_gray is None:
            raise AugmentError(
                f"goal kind {kind!r} needs the translator's sketch T(goal), none given"
            )
        gray = _check_sketch(line_sketch_gray, goal.shape)
    stroke = params.get("stroke_px")
    if stroke:
        gray = stroke_thickness(gray, int(stroke))
    gray = warp(gray, m, "white")
    if kind == "color":
        color = warp(blurred(goal, blur_sigma(goal.shape, cfg)), m, "replicate")
        return colorize(gray, color, cfg.color_wash)
    return line_sketch(gray)


def _check_goal(goal_rgb: np.ndarray) -> np.ndarray:
    g = np.asarray(goal_rgb)
    if g.dtype != np.uint8 or g.ndim != 3 or g.shape[2] != 3 or g.shape[0] < 2 or g.shape[1] < 2:
        raise AugmentError(f"goal must be uint8 (H, W, 3) RGB, got {g.dtype} {g.shape}")
    return g


def _check_sketch(sketch: np.ndarray, goal_shape: tuple[int, ...]) -> np.ndarray:
    """The sketch as uint8 (H, W) at the goal's size (T gives it at the input size already)."""
    s = np.asarray(sketch)
    if s.dtype != np.uint8:
        raise AugmentError(f"sketch must be uint8, got {s.dtype}")
    if s.ndim == 3 and s.shape[2] == 1:
        s = s[:, :, 0]
    elif s.ndim == 3 and s.shape[2] == 3:
        s = cv2.cvtColor(s, cv2.COLOR_RGB2GRAY)
    if s.ndim != 2:
        raise AugmentError(f"sketch must be uint8 (H, W) gray, got shape {s.shape}")
    h, w = goal_shape[:2]
    if s.shape != (h, w):
        s = cv2.resize(
            s, (w, h), interpolation=cv2.INTER_AREA if s.shape[0] > h else cv2.INTER_LINEAR
        )
    return np.ascontiguousarray(s)
