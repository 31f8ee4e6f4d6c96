"""The goal each policy is shown, made from a scenario's hindsight goal (its expert's final frame).

- ``line``, ``color``, ``sobel``, ``image``: exactly what relabel makes (``augment.goal_variants``
  with the default AugmentConfig, T for line and colour), undistorted: eval measures the policy,
  not A's random distortion.
- ``freehand``: a style never used in training, drawn from the goal frame's ground-truth
  segmentation (``sim.sketches.draw_sketch``) with wobbly strokes, left-out details, a
  perspective jitter, then a scale jitter of the whole drawing and gaps erased from the strokes,
  every draw seeded from (seed, scenario id). Drawn from the state the goal image shows: for
  H3 (``distractors_after``) without the distractors added after the goal was made.
- ``language``: the scenario's instruction.
- ``dir``: ``DIR/sketches/<scenario id>_NN.png`` as ``sketchify annotate`` writes them (the
  lowest NN), resized to the frame size.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from sketchify.eval.errors import EvalError

FREEHAND_SCALE = 0.12  # +- fraction of the drawing's size
FREEHAND_SHIFT = 0.05  # +- fraction of the image side
FREEHAND_GAPS = (2, 6)  # stroke gaps erased, inclusive range
FREEHAND_GAP_SIZE = 0.06  # gap side, fraction of the image side


def style_rng(seed: int, scenario_id: str, stream: str) -> np.random.Generator:
    """A generator that depends only on (seed, scenario id, stream)."""
    h = hashlib.sha256(f"{seed}/{scenario_id}/{stream}".encode()).digest()
    return np.random.default_rng(int.from_bytes(h[:8], "little"))


def make_goal(style: str, scenario: Any, seed: int, translate: Callable[[np.ndarray], np.ndarray],
              goal_dir: Path | None = None, view: tuple[float, float, float] | None = None,
              size: int = 0) -> np.ndarray | str:
    """The goal of ``style`` for ``scenario``: uint8 (H, W, 3) RGB, or the instruction. With a
    ``view`` (the policy's goal view, relabel's [goal] view) the goal shows that square of the
    frame at ``size`` pixels, made as relabel made the training goals: T and Sobel run on the
    cut-out, a drawn goal (free-hand, annotated) is cut from the whole frame's drawing."""
    from sketchify.goals.augment import goal_variants, view_crop

    if style == "language":
        return scenario.instruction
    image = view_crop(np.array(scenario.goal_image), view, size)
    if style == "image":
        return image
    if style == "sobel":
        return goal_variants(image, None)["sobel"]
    if style in ("line", "color"):
        return goal_variants(image, translate(image))[style]
    if style == "freehand":
        return view_crop(freehand_sketch(scenario, seed), view, size)
    if style == "dir":
        if goal_dir is None:
            raise EvalError("goal style 'dir' without a sketch folder")
        return view_crop(annotated_sketch(goal_dir, scenario.id, scenario.image_size), view, size)
    raise EvalError(f"unknown goal style {style!r}")


def annotated_sketch(goal_dir: Path, scenario_id: str, size: int) -> np.ndarray:
    folder = goal_dir / "sketches"
    found = sorted(folder.glob(f"{scenario_id}_[0-9][0-9].png"))
    if not found:
        raise EvalError(f"{folder}: no sketch for scenario {scenario_id} (expected {scenario_id}_NN.png)")
    image = cv2.imread(str(found[0]), cv2.IMREAD_COLOR)
    if image is None:
        raise EvalError(f"{found[0]}: not a readable image")
    image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    if image.shape[:2] != (size, size):
        image = cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA)
    return image


def goal_scene(scenario: Any) -> tuple[Any, Any]:
    """(scene, goal state) the goal image was made from. H3's ``distractors_after`` adds its
    distractors to the start scene after the goal was made, and its goal state carries them
    (standing still); the goal image, line, colour and Sobel goals show none of them, so neither
    may the free-hand sketch: the distractors (the last placements) are dropped here."""
    from dataclasses import replace

    sc, goal = scenario.scene, scenario.goal
    if scenario.variant != "distractors_after" or not sc.distractors:
        return sc, goal
    k = sc.distractors
    return (replace(sc, placements=sc.placements[:-k], distractors=0),
            replace(goal, objects=goal.objects[:-k]))


def render_goal(scenario: Any) -> tuple[np.ndarray, np.ndarray, Any, Any]:
    """The goal state re-rendered (the scenario keeps only the RGB frame): (rgb, segmentation,
    scene parts, robot parts) for ``sim.sketches.draw_sketch``."""
    from sketchify.sim.scenarios import restore_state
    from sketchify.sim.scene import build_world
    from sketchify.sim.sketches import scene_parts

    scene, goal = goal_scene(scenario)
    world = build_world(scene, scenario.image_size)
    try:
        restore_state(world, goal)
        rgb, seg = world.render(segmentation=True)
        task = {world.objects[i].uid for i in (scene.target, scene.reference) if i is not None}
        parts, robot = scene_parts(world, task)
    finally:
        world.close()
    return rgb, seg, parts, robot


def freehand_sketch(scenario: Any, seed: int) -> np.ndarray:
    """uint8 (H, W, 3): the goal frame drawn as a hurried person would (see the module doc)."""
    from sketchify.sim.sketches import SketchStyle, draw_sketch

    style = SketchStyle("freehand", width=2.5, wobble=3.0, simplify=0.015, omit=0.4, jitter=0.04)
    rgb, seg, parts, robot = render_goal(scenario)
    rng = style_rng(seed, scenario.id, "freehand")
    gray = draw_sketch(rgb, seg, parts, robot, style, rng)
    gray = _scale_jitter(gray, rng)
    gray = _erase_gaps(gray, rng)
    return np.repeat(gray[:, :, None], 3, axis=2)


def _scale_jitter(gray: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    h, w = gray.shape
    s = 1.0 + float(rng.uniform(-FREEHAND_SCALE, FREEHAND_SCALE))
    tx, ty = (rng.uniform(-FREEHAND_SHIFT, FREEHAND_SHIFT, 2) * (w, h)).tolist()
    m = np.float32([[s, 0, (1 - s) * w / 2 + tx], [0, s, (1 - s) * h / 2 + ty]])
    return cv2.warpAffine(gray, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                          borderValue=255)


def _erase_gaps(gray: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """White out a few small squares centred on ink: strokes with gaps, missing bits."""
    out = gray.copy()
    ys, xs = np.nonzero(gray < 128)
    if len(xs) == 0:
        return out
    side = max(2, round(FREEHAND_GAP_SIZE * gray.shape[1]))
    for _ in range(int(rng.integers(FREEHAND_GAPS[0], FREEHAND_GAPS[1] + 1))):
        k = int(rng.integers(len(xs)))
        x0, y0 = xs[k] - side // 2, ys[k] - side // 2
        out[max(0, y0):y0 + side, max(0, x0):x0 + side] = 255
    return out
