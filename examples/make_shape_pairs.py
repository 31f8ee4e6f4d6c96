"""Write synthetic image/sketch pairs for ``sketchify finetune-gan``: coloured shapes and their outlines.

Each image is a few overlapping filled shapes (circles, ellipses, rectangles, polygons) on a shaded
background; each sketch is the visible outline, black on white, one per stroke width (several
"annotators" per image, as in the Contour Drawing Dataset). Deterministic: the same arguments
write the same bytes.

    python examples/make_shape_pairs.py --out out/shape-pairs --count 600 --size 128
    sketchify finetune-gan --data out/shape-pairs --out out/ft --netD patch \\
        --load-size 143 --fine-size 128 --arch resnet_6blocks --ngf 16
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, type=Path, help="folder to write images/ and sketches/ into")
    parser.add_argument("--count", type=int, default=600, help="number of pairs")
    parser.add_argument("--size", type=int, default=128, help="image side in pixels")
    parser.add_argument("--seed", type=int, default=0, help="seed of the drawing")
    parser.add_argument("--stroke-widths", type=int, nargs="+", default=[2, 3],
                        help="one sketch per stroke width, in pixels")
    parser.add_argument("--max-shapes", type=int, default=5, help="most shapes in one image")
    parser.add_argument("--textured", type=float, default=0.0, metavar="FRACTION",
                        help="fraction of pairs with textured shapes and background (domain randomisation)")
    parser.add_argument("--layout", choices=("robot", "contour-drawing"), default="robot",
                        help="images/ + sketches/ (robot) or image/ + sketch-rendered/width-5/")
    args = parser.parse_args(argv)

    from sketchify.translate.shape_pairs import write_shape_pairs

    names = write_shape_pairs(args.out, args.count, size=args.size, seed=args.seed,
                              stroke_widths=args.stroke_widths, layout=args.layout,
                              max_shapes=args.max_shapes, textured=args.textured)
    print(f"{args.out}: {len(names)} pairs, {len(args.stroke_widths)} sketch(es) each")
    return 0


if __name__ == "__main__":
    sys.exit(main())
