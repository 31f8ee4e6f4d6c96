"""Ground-truth goal sketches without a GAN, from the renderer's segmentation buffer.

The paper's "minimal line sketch": the counter's edges, the cabinet with its drawers and
handles, and the task's objects as black strokes on white; never the robot (its pixels, grown
by the stroke width, are wiped, which also removes the occlusion edges it makes). Styles emulate
different people: stroke width, hand wobble (perturbed polylines), contour simplification,
omitted details, optional colour infill and free-hand perspective jitter. Every random draw comes
from the generator passed in, so a (scene, style, seed) gives the same sketch.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from sketchify.io import write_png

LINK_SHIFT = 24


@dataclass(frozen=True)
class SketchStyle:
    name: str
    width: float = 1.0  # stroke width at 256 px (scaled with the image)
    wobble: float = 0.0  # hand wobble amplitude, px at 256
    simplify: float = 0.004  # approxPolyDP epsilon as a fraction of the contour's perimeter
    omit: float = 0.0  # probability of leaving out each non-task part (handles, distractors, ...)
    infill: bool = False  # light colour fill of each part (a colourised sketch)
    jitter: float = 0.0  # perspective jitter of the whole drawing, fraction of the image side


STYLES: dict[str, SketchStyle] = {
    s.name: s
    for s in (
        SketchStyle("clean", width=1.5),
        SketchStyle("bold", width=3.0, simplify=0.01),
        SketchStyle("wobbly", width=2.0, wobble=1.6, simplify=0.006),
        SketchStyle("sparse", width=2.0, simplify=0.03, omit=0.5),
        SketchStyle("hasty", width=2.5, wobble=2.5, simplify=0.02, omit=0.3, jitter=0.03),
        SketchStyle("colour", width=2.0, wobble=1.0, infill=True),
    )
}
LINE_STYLES = tuple(n for n, s in STYLES.items() if not s.infill)


@dataclass(frozen=True)
class Part:
    """One thing to draw: a segmentation value and whether the task needs it."""

    value: int  # objectUid + ((linkIndex + 1) << 24)
    essential: bool


def seg_value(uid: int, link: int = -1) -> int:
    return uid + ((link + 1) << LINK_SHIFT)


def scene_parts(world: Any, task_uids: set[int], distractors: bool = True) -> tuple[list[Part], int]:
    """The parts of ``world`` a sketch draws, and the robot's uid (never drawn)."""
    import pybullet as p

    parts = [Part(seg_value(world.counter), True), Part(seg_value(world.cabinet), True)]
    for j in range(p.getNumJoints(world.cabinet, physicsClientId=world.client)):
        parts.append(Part(seg_value(world.cabinet, j), j % 2 == 0))  # drawers essential, handles detail
    for obj in world.objects:
        if obj.uid in task_uids:
            parts.append(Part(seg_value(obj.uid), True))
        elif distractors:
            parts.append(Part(seg_value(obj.uid), False))
    return parts, world.robot


def _wobble(pts: np.ndarray, amp: float, rng: np.random.Generator) -> np.ndarray:
    """Resample a closed polyline every ~3 px and push it along a smooth random offset."""
    if amp <= 0 or len(pts) < 3:
        return pts
    closed = np.vstack([pts, pts[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    total = float(seg.sum())
    n = max(8, int(total / 3))
    s = np.concatenate([[0], np.cumsum(seg)])
    t = np.linspace(0, total, n, endpoint=False)
    out = np.stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])], axis=1)
    noise = rng.normal(0, 1, (n, 2))
    k = max(3, n // 8)
    kernel = np.ones(k) / k
    smooth = np.stack([np.convolve(np.tile(noise[:, i], 3), kernel, "same")[n : 2 * n] for i in range(2)], 1)
    smooth /= max(1e-6, float(np.abs(smooth).max()))
    return out + smooth * amp


def draw_sketch(
    rgb: np.ndarray, seg: np.ndarray, parts: list[Part], robot_uid: int, style: SketchStyle, rng: np.random.Generator
) -> np.ndarray:
    """uint8 (H, W) gray line sketch, or (H, W, 3) RGB when the style fills colour."""
    h, w = seg.shape
    scale = w / 256.0
    canvas = np.full((h, w, 3), 255, np.uint8)
    width = max(1, round(style.width * scale))
    homography = None
    if style.jitter > 0:
        src = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
        dst = src + rng.uniform(-style.jitter, style.jitter, (4, 2)).astype(np.float32) * w
        homography = cv2.getPerspectiveTransform(src, dst)
    strokes: list[np.ndarray] = []
    for part in parts:
        if not part.essential and rng.random() < style.omit:
            continue
        mask = (seg == part.value).astype(np.uint8)
        if mask.sum() < 6 * scale * scale:
            continue
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        for c in contours:
            if cv2.contourArea(c) < 4 * scale * scale:
                continue
            eps = style.simplify * cv2.arcLength(c, True)
            pts = cv2.approxPolyDP(c, eps, True).reshape(-1, 2).astype(np.float64)
            pts = _wobble(pts, style.wobble * scale, rng)
            if homography is not None:
                pts = cv2.perspectiveTransform(pts.reshape(-1, 1, 2), homography).reshape(-1, 2)
            strokes.append(np.round(pts).astype(np.int32))
            if style.infill:
                colour = rgb[mask.astype(bool)].mean(axis=0)
                light = tuple(int(v) for v in (255 - (255 - colour) * 0.45))
                cv2.fillPoly(canvas, [strokes[-1]], light[::-1], lineType=cv2.LINE_AA)
    for pts in strokes:
        cv2.polylines(canvas, [pts], True, (0, 0, 0), width, lineType=cv2.LINE_AA)
    # Wipe the robot (grown by the stroke width): no stroke may fall on it.
    robot = ((seg & ((1 << LINK_SHIFT) - 1)) == robot_uid).astype(np.uint8)
    grow = 2 * width + 1 + int(style.wobble * scale)
    robot = cv2.dilate(robot, np.ones((grow, grow), np.uint8)).astype(bool)
    canvas[robot] = 255
    if style.infill:
        return canvas[:, :, ::-1].copy()  # RGB
    return canvas[:, :, 0].copy()


def goal_and_sketches(
    scene: Any, image_size: int, styles: tuple[str, ...], seed: int, randomize: bool = False
) -> tuple[bool, np.ndarray, list[np.ndarray]]:
    """Run the expert on ``scene``; return (success, goal RGB, one sketch per style).
    ``randomize``: domain randomisation of the picture (``randomized_render``); the sketches
    are drawn from the same segmentation, so they are the same kind of drawing."""
    from sketchify.sim.scene import build_world
    from sketchify.sim.skills import rollout

    world = build_world(scene, image_size)
    try:
        ok = rollout(scene, world)
        if randomize:
            rgb, seg = randomized_render(world, np.random.default_rng([seed, 11]))
        else:
            rgb, seg = world.render(segmentation=True)
        task_uids = {world.objects[i].uid for i in (scene.target, scene.reference) if i is not None}
        parts, robot = scene_parts(world, task_uids)
    finally:
        world.close()
    sketches = []
    for k, name in enumerate(styles):
        rng = np.random.default_rng([seed, k])
        sketches.append(draw_sketch(rgb, seg, parts, robot, STYLES[name], rng))
    return ok, rgb, sketches


def randomized_render(world: Any, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The goal picture under domain randomisation, and its segmentation: the head camera moved
    (eye +-8 cm, target +-5 cm, field of view 44-60 deg), the light drawn (direction, colour,
    ambient / diffuse / specular, shadows), every surface -- counter, floor, cabinet, robot,
    objects and the background -- retextured over its own shading (``sketchify.textures``),
    then exposure, contrast, white balance, blur and noise."""
    from sketchify.sim.world import CAMERA_EYE, CAMERA_FOV, CAMERA_TARGET
    from sketchify.textures import photometric, retexture

    eye = tuple(float(v) for v in np.asarray(CAMERA_EYE) + rng.uniform(-0.08, 0.08, 3))
    target = tuple(float(v) for v in np.asarray(CAMERA_TARGET) + rng.uniform(-0.05, 0.05, 3))
    world.set_camera(eye, target, float(rng.uniform(CAMERA_FOV - 8, CAMERA_FOV + 8)))
    direction = (float(rng.uniform(-1, 1)), float(rng.uniform(-1, 1)), float(rng.uniform(0.3, 1.5)))
    light = {
        "lightDirection": direction,
        "lightColor": tuple(float(v) for v in rng.uniform(0.8, 1.0, 3)),
        "lightAmbientCoeff": float(rng.uniform(0.3, 0.8)),
        "lightDiffuseCoeff": float(rng.uniform(0.3, 0.8)),
        "lightSpecularCoeff": float(rng.uniform(0.0, 0.5)),
        "shadow": int(rng.random() < 0.5),
    }
    rgb, seg = world.render(segmentation=True, light=light)
    assert seg is not None
    rgb = retexture(rgb, seg, np.unique(seg).tolist(), rng)
    return photometric(rgb, rng), seg


def write_pairs(
    out: Path, episodes: int, styles: tuple[str, ...], seed: int = 0, image_size: int = 256,
    distractors: int = 2, sketches: int = 0, progress: Any = None, randomize: float = 0.0,
) -> int:
    """DIR/images/<name>.png and DIR/sketches/<name>_NN.png (finetune-gan's robot layout) for
    goal states the experts reached; returns the number of images written. ``randomize``: the
    fraction of scenes rendered with domain randomisation (``randomized_render``), each with
    0-3 more distractors as clutter; which ones is a seeded draw."""
    from sketchify.sim.errors import SceneError, SimError
    from sketchify.sim.scene import TASKS, sample_scene

    unknown = [s for s in styles if s not in STYLES]
    if unknown:
        raise SimError(f"unknown sketch style {unknown[0]!r} (known: {', '.join(STYLES)})")
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "sketches").mkdir(parents=True, exist_ok=True)
    written = 0
    for i in range(episodes):
        task, s = TASKS[i % len(TASKS)], seed + i
        draw = np.random.default_rng([s, 13])
        randomized = bool(draw.random() < randomize)
        clutter = min(9, distractors + int(draw.integers(0, 4))) if randomized else distractors
        try:
            scene = sample_scene(task, s, distractors=clutter)
        except SceneError as err:  # a crowded seed is skipped, like a failed expert
            logging.getLogger("sketchify.sim").warning("%s: %s skipped", err, task)
            if progress is not None:
                progress.update(1)
            continue
        rng = np.random.default_rng([s, 7])
        chosen = styles if sketches <= 0 else tuple(rng.choice(styles, size=sketches, replace=True))
        ok, rgb, drawn = goal_and_sketches(scene, image_size, chosen, s, randomize=randomized)
        if progress is not None:
            progress.update(1)
        if not ok:
            continue
        name = f"{task}-{s}"
        write_png(out / "images" / f"{name}.png", rgb)
        for k, sk in enumerate(drawn):
            write_png(out / "sketches" / f"{name}_{k:02d}.png", sk)
        written += 1
    return written
