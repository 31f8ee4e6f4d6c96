"""Image preprocessing shared by training and inference: RT-1's crop, then a square resize.

Training takes a random crop (side ``crop_scale`` of the image, same box for every frame of a
window and its goal, so early fusion stays pixel-aligned); inference takes the centred crop of the
same size, so the policy sees the same scale in both. Both crops are taken within the policy's
``view``, a fixed square of the camera image (the whole image by default): with a fixed camera it
spends the pixels on the workspace.
"""

from __future__ import annotations

import cv2
import numpy as np

CropBox = tuple[float, float, float]  # (x0, y0, side), relative to the image
WHOLE: CropBox = (0.0, 0.0, 1.0)


def within(view: CropBox, box: CropBox) -> CropBox:
    """``box``, relative to the square ``view`` of the image, as a box of the whole image."""
    return (view[0] + box[0] * view[2], view[1] + box[1] * view[2], box[2] * view[2])


def relative_to(view: CropBox, box: CropBox) -> CropBox:
    """``box`` of the whole image as a box of the square ``view`` (the inverse of ``within``):
    where a crop lies in a goal that shows only ``view``."""
    return ((box[0] - view[0]) / view[2], (box[1] - view[1]) / view[2], box[2] / view[2])


def centre_box(scale: float, view: CropBox = WHOLE) -> CropBox:
    off = (1.0 - scale) / 2
    return within(view, (off, off, scale))


def random_box(scale: float, rng: np.random.Generator, view: CropBox = WHOLE) -> CropBox:
    x0, y0 = rng.uniform(0.0, 1.0 - scale, size=2)
    return within(view, (float(x0), float(y0), scale))


def crop_resize(image: np.ndarray, box: CropBox, size: int) -> np.ndarray:
    """uint8 (H, W, 3) -> uint8 (size, size, 3): the box cut out and resized to a square."""
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"expected uint8 (H, W, 3), got {image.dtype} {image.shape}")
    h, w = image.shape[:2]
    x0, y0, side = box
    left, top = round(x0 * w), round(y0 * h)
    right, bottom = max(left + 1, round((x0 + side) * w)), max(top + 1, round((y0 + side) * h))
    crop = image[top:bottom, left:right]
    shrink = crop.shape[0] > size or crop.shape[1] > size
    return cv2.resize(crop, (size, size), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
