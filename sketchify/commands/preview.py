"""``sketchify preview OUT --out grid.png``: a contact sheet of relabelled shards."""

from __future__ import annotations

import argparse

HELP = "contact sheet of relabelled shards: frame | goal | policy goal | line | colour | Sobel"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "shards", metavar="OUT", help="relabel output directory (or one shard .tar)"
    )
    parser.add_argument(
        "--out", dest="dest", required=True, metavar="PNG", help="where to write the contact sheet"
    )
    parser.add_argument(
        "--n", type=int, default=16, help="episodes to show, one row each (default 16)"
    )
    parser.add_argument(
        "--translator",
        metavar="CKPT",
        default=None,
        help="translator for the line / colour columns (default: the manifest's, else the bundled one)",
    )
    parser.add_argument("--tile", type=int, default=160, help="tile width in pixels (default 160)")


def run(args: argparse.Namespace) -> int:
    from sketchify.errors import UsageError
    from sketchify.relabel.preview import contact_sheet

    if args.n < 1:
        raise UsageError(f"--n {args.n}: must be at least 1")
    if not 32 <= args.tile <= 1024:
        raise UsageError(f"--tile {args.tile}: must be in 32..1024")
    rows, (width, height) = contact_sheet(
        args.shards, args.dest, n=args.n, translator=args.translator, tile=args.tile
    )
    print(f"{args.dest}: {rows} episodes, {width}x{height} px")
    return 0
