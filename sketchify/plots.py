"""Training curves drawn with OpenCV (matplotlib is not a dependency): one panel of values
against steps, shared by finetune-gan's and distill's ``loss_curve.png``."""

from __future__ import annotations

import cv2
import numpy as np


def panel(img: np.ndarray, title: str, xs: np.ndarray, ys: np.ndarray, smooth: bool) -> None:
    """``ys`` against ``xs`` drawn into ``img`` (BGR, in place) under ``title``: ``smooth``, a
    light raw line and a dark moving average (per-step losses); else points joined (evaluations)."""
    h, w = img.shape[:2]
    left, right, top, bottom = 60, 15, 30, 35
    cv2.putText(img, title, (left, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.rectangle(img, (left, top), (w - right, h - bottom), (0, 0, 0), 1)
    finite = np.isfinite(ys)
    if not finite.any():
        return
    xs, ys = xs[finite], ys[finite]
    y_lo, y_hi = float(ys.min()), float(ys.max())
    if y_hi - y_lo < 1e-12:
        y_lo, y_hi = y_lo - 0.5, y_hi + 0.5
    x_lo, x_hi = float(xs.min()), float(max(xs.max(), xs.min() + 1))

    def to_px(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        px = left + (x - x_lo) / (x_hi - x_lo) * (w - right - left)
        py = (h - bottom) - (y - y_lo) / (y_hi - y_lo) * (h - bottom - top)
        return np.stack([px, py], axis=1).round().astype(np.int32)

    for text, y in ((f"{y_hi:.4g}", top + 5), (f"{y_lo:.4g}", h - bottom)):
        cv2.putText(img, text, (2, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    for text, x in ((f"{int(x_lo)}", left), (f"{int(x_hi)}", w - right - 40)):
        cv2.putText(img, text, (x, h - bottom + 15), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "step", (w // 2 - 15, h - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    if smooth and len(ys) > 1:
        cv2.polylines(img, [to_px(xs, ys)], False, (235, 200, 170), 1, cv2.LINE_AA)
        window = max(1, len(ys) // 50)
        avg = np.convolve(ys, np.ones(window) / window, mode="valid")
        cv2.polylines(img, [to_px(xs[window - 1:], avg)], False, (160, 60, 0), 2, cv2.LINE_AA)
    else:
        pts = to_px(xs, ys)
        if len(pts) > 1:
            cv2.polylines(img, [pts], False, (0, 0, 200), 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, (int(p[0]), int(p[1])), 3, (0, 0, 200), -1, cv2.LINE_AA)
