"""Compare translators on held-out pairs and on real photographs; write a contact sheet.

For each pair folder (``finetune-gan``'s layouts) it scores every translator on the folder's
held-out pairs (the same name-hash split ``finetune-gan`` uses, so pairs a translator was trained
on are never scored): F-score of the strokes against the best reference (1 px tolerance) and the
ink, the share of stroke pixels. For the photographs there is no reference; it prints the ink
(thick blobs: a high share) and the F-score against Canny edges of the photo (a rough proxy for
"draws outlines"), and writes a contact sheet, one row per photo: photo | each translator.

    python examples/translator_report.py --translators OLD.safetensors NEW.safetensors \\
        --pairs out/sim-pairs out/dr-pairs --photos photos/ --sheet docs/default_translator_photos.png

Photographs that ship with packages: matplotlib's ``sample_data/grace_hopper.jpg``, and
scikit-image's ``skimage/data/`` (``pip download scikit-image --no-deps``, then unzip
``astronaut.png``, ``coffee.png``, ``chelsea.png``, ``motorcycle_left.png``, ``rocket.jpg``,
``camera.png``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

CELL = 160  # contact-sheet cell side, px


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--translators", nargs="+", required=True, help="checkpoints ('default': the bundled one)")
    parser.add_argument("--names", nargs="+", help="a column name per translator")
    parser.add_argument("--pairs", nargs="*", default=[], type=Path, help="pair folders to score (held-out split)")
    parser.add_argument("--heldout-fraction", type=float, default=0.1, help="as finetune-gan's")
    parser.add_argument("--photos", type=Path, help="a folder of photographs")
    parser.add_argument("--sheet", type=Path, help="write the photo contact sheet here (PNG)")
    args = parser.parse_args(argv)

    from sketchify.translate import Translator

    names = args.names or [Path(t).stem for t in args.translators]
    models = [Translator.load(None if t == "default" else t, precision="fp32") for t in args.translators]
    for folder in args.pairs:
        for name, (f, ink, n) in zip(names, (_score_pairs(m, folder, args) for m in models), strict=True):
            print(f"{folder.name:>14s}  {name:>12s}  held-out {n:3d}  F {f:.3f}  ink {ink:.3f}")
    if args.photos is not None:
        photos = sorted(p for p in args.photos.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
        from sketchify.errors import SketchifyError
        from sketchify.translate.data import read_rgb

        rows = []
        for photo in photos:
            try:
                rgb = read_rgb(photo)
            except SketchifyError as err:  # one bad file: said, and the others still scored
                print(f"skipped: {err}", file=sys.stderr)
                continue
            sketches = [m.translate([rgb])[0] for m in models]
            edges = _canny(rgb, sketches[0].shape)
            cells = [_cell(rgb)] + [_cell(s) for s in sketches]
            rows.append(np.hstack(cells))
            for name, s in zip(names, sketches, strict=True):
                print(f"{photo.name:>20s}  {name:>12s}  ink {_ink(s):.3f}  F vs Canny {_f(s, edges):.3f}")
        if args.sheet is not None and rows:
            header = _header(["photo", *names])
            cv2.imwrite(str(args.sheet), cv2.cvtColor(np.vstack([header, *rows]), cv2.COLOR_RGB2BGR))
            print(f"wrote {args.sheet}")
    return 0


def _score_pairs(model, folder: Path, args: argparse.Namespace) -> tuple[float, float, int]:
    from sketchify.translate.data import find_pairs, load_heldout, split_heldout
    from sketchify.translate.finetune import heldout_fscore

    _, pairs = find_pairs(folder)
    _, held = split_heldout(pairs, args.heldout_fraction)
    decoded = load_heldout(held, model.load_size)  # images and references at T's size
    outs = model.translate([d.image for d in decoded])  # at the input's size: the same
    return heldout_fscore(outs, decoded), float(np.mean([_ink(o) for o in outs])), len(decoded)


def _ink(sketch: np.ndarray) -> float:
    return float((sketch < 128).mean())


def _canny(rgb: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Canny edges of the photo, drawn like a sketch (black on white), at the sketch's size."""
    gray = cv2.cvtColor(cv2.resize(rgb, shape[::-1], interpolation=cv2.INTER_AREA), cv2.COLOR_RGB2GRAY)
    edges = cv2.Canny(cv2.GaussianBlur(gray, (0, 0), 1.5), 50, 150)
    return np.where(edges > 0, 0, 255).astype(np.uint8)


def _f(sketch: np.ndarray, reference: np.ndarray) -> float:
    from sketchify.translate.finetune import fscore

    return fscore(sketch, reference, tolerance=2)


def _cell(image: np.ndarray) -> np.ndarray:
    rgb = image if image.ndim == 3 else np.repeat(image[:, :, None], 3, axis=2)
    h, w = rgb.shape[:2]
    s = CELL / max(h, w)
    small = cv2.resize(rgb, (round(w * s), round(h * s)), interpolation=cv2.INTER_AREA)
    cell = np.full((CELL, CELL, 3), 255, np.uint8)
    y, x = (CELL - small.shape[0]) // 2, (CELL - small.shape[1]) // 2
    cell[y:y + small.shape[0], x:x + small.shape[1]] = small
    return cell


def _header(titles: list[str]) -> np.ndarray:
    bar = np.full((24, CELL * len(titles), 3), 255, np.uint8)
    for k, title in enumerate(titles):
        cv2.putText(bar, title, (k * CELL + 6, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return bar


if __name__ == "__main__":
    sys.exit(main())
