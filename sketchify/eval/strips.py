"""A rollout strip per episode, to judge it at a glance:

goal as the policy saw it | goal frame (goal centroids +) | a few frames | final frame (goal
centroids + in green, achieved centroids o in red), each panel labelled, a header line with the
scenario, the policy and the metrics.
"""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from sketchify.io import write_png

PANEL = 192  # displayed panel side (frames are upscaled)
LABEL_H = 22
HEADER_H = 26
GAP = 4
MIDDLE_FRAMES = 4
GOAL_COLOUR = (0, 170, 0)
ACHIEVED_COLOUR = (220, 0, 0)
FONT = cv2.FONT_HERSHEY_SIMPLEX


def _panel(image: np.ndarray) -> np.ndarray:
    img = image if image.ndim == 3 else np.repeat(image[:, :, None], 3, axis=2)
    return cv2.resize(np.ascontiguousarray(img), (PANEL, PANEL), interpolation=cv2.INTER_NEAREST)


def _text_panel(text: str) -> np.ndarray:
    img = np.full((PANEL, PANEL, 3), 255, np.uint8)
    for i, line in enumerate(textwrap.wrap(f'"{text}"', 20)[:8]):
        cv2.putText(img, line, (6, 24 + 20 * i), FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def _marks(img: np.ndarray, pixels: np.ndarray | None, scale: float, colour: tuple, cross: bool) -> None:
    if pixels is None:
        return
    for u, v in pixels:
        c = (round(u * scale), round(v * scale))
        if cross:
            cv2.drawMarker(img, c, colour, cv2.MARKER_CROSS, 16, 2, cv2.LINE_AA)
        else:
            cv2.circle(img, c, 7, colour, 2, cv2.LINE_AA)


def _labelled(img: np.ndarray, label: str) -> np.ndarray:
    band = np.full((LABEL_H, PANEL, 3), 255, np.uint8)
    cv2.putText(band, label, (4, 16), FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([band, img])


def _middle(steps: int, best: int) -> list[int]:
    picks = {int(x) for x in np.rint(np.linspace(0, steps, MIDDLE_FRAMES + 1)[:-1])}
    picks.add(best)
    picks.discard(steps)
    return sorted(picks)[-MIDDLE_FRAMES - 1:]


def strip_frames(steps: int, best: int) -> list[int]:
    """Frame indices a strip shows: a few evenly spaced, the best-aligned and the last."""
    return [*_middle(steps, best), steps]


def strip_image(spec: Any, scenario: Any, goal: np.ndarray | str, rollout: Any) -> np.ndarray:
    """uint8 (H, W, 3) RGB strip of one episode."""
    m = rollout.metrics
    scale = PANEL / scenario.image_size
    steps, best = m["steps"], m["best_frame"]
    panels = []
    if spec.goal_style != "none":  # the baselines read no goal
        shown = "goal: " + spec.goal_style
        panels.append(_labelled(_text_panel(goal) if isinstance(goal, str) else _panel(goal), shown))
    g = _panel(scenario.goal_image)
    _marks(g, rollout.goal_pixels, scale, GOAL_COLOUR, cross=True)
    panels.append(_labelled(g, "goal frame (+ goal)"))
    for t in _middle(steps, best):
        f = _panel(rollout.frames[t])
        _marks(f, rollout.pixels[t], scale, ACHIEVED_COLOUR, cross=False)
        panels.append(_labelled(f, f"t={t}" + (" best" if t == best else "")))
    f = _panel(rollout.frames[steps])
    _marks(f, rollout.goal_pixels, scale, GOAL_COLOUR, cross=True)
    _marks(f, rollout.pixels[steps], scale, ACHIEVED_COLOUR, cross=False)
    panels.append(_labelled(f, f"final t={steps}" + (" best" if steps == best else "")))
    sep = np.full((PANEL + LABEL_H, GAP, 3), 255, np.uint8)
    row = np.hstack([x for p in panels for x in (p, sep)][:-1])
    verdict = "SUCCESS" if m["success"] else "failure"
    text = (f"{spec.scenario_id} | {spec.policy} | {verdict} | rmse {m['rmse_px']:.1f} px "
            f"(final {m['final_rmse_px']:.1f}) | steps {steps} | right object: "
            f"{'yes' if m['right_object'] else 'no'}"
            f"{' | excessive retry' if m['excessive_retry'] else ''}")
    colour = (0, 120, 0) if m["success"] else (170, 0, 0)
    width = max(row.shape[1], cv2.getTextSize(text, FONT, 0.5, 1)[0][0] + 12)
    header = np.full((HEADER_H, width, 3), 255, np.uint8)
    cv2.putText(header, text, (6, 18), FONT, 0.5, colour, 1, cv2.LINE_AA)
    row = np.hstack([row, np.full((row.shape[0], width - row.shape[1], 3), 255, np.uint8)])
    return np.vstack([header, row])


def write_strip(path: Path, spec: Any, scenario: Any, goal: np.ndarray | str, rollout: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_png(path, strip_image(spec, scenario, goal, rollout))
