"""``sketchify annotate (IMAGES... | --from-shards OUT) --out DIR``: the sketching web page.

Serves the page on http://127.0.0.1:PORT/ (printed) until Ctrl+C. An image that cannot be read
is reported on one line and the others are still served; the exit code is then 3.
"""

from __future__ import annotations

import argparse
import contextlib
import sys

HELP = "web page for drawing goal sketches over robot images (127.0.0.1 only)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("images", nargs="*", metavar="IMAGE",
                        help="image files (PNG/JPEG), folders of them, or sim scenario folders")
    parser.add_argument("--from-shards", metavar="OUT",
                        help="sketch the hindsight goal frames of relabelled shards instead")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="where images/, sketches/, annotations.jsonl and drafts/ go "
                             "(the layout finetune-gan --data DIR reads)")
    parser.add_argument("--annotator", default="anonymous",
                        help="who draws (letters, digits, '_', '-'); recorded with every sketch")
    parser.add_argument("--port", type=int, default=0,
                        help="port on 127.0.0.1 (default: a free one, printed)")
    parser.add_argument("--mode", choices=("line", "freehand"), default="line",
                        help="line: draw over the image; freehand: the image beside a blank canvas")
    parser.add_argument("--open", action="store_true", help="open the page in the default browser")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from sketchify.annotate import (
        AnnotateConfig,
        AnnotateError,
        SketchStore,
        collect_images,
        items_from_shards,
        make_server,
    )
    from sketchify.errors import UsageError

    if bool(args.images) == bool(args.from_shards):
        raise UsageError("give IMAGE... or --from-shards OUT (one of the two)")
    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port {args.port}: must be 0-65535")
    try:
        config = AnnotateConfig(out=Path(args.out), annotator=args.annotator, mode=args.mode)
    except AnnotateError as err:
        raise UsageError(f"--annotator: {err}") from err
    if args.from_shards:
        items, failures = items_from_shards(args.from_shards)
    else:
        items, failures = collect_images(args.images)
    store = SketchStore(config, items)
    failures += store.failures
    for failure in failures:
        print(f"sketchify annotate: skipped {failure.path}: {failure.reason}", file=sys.stderr)
    if not store.items:
        raise AnnotateError("no image to sketch" + (" (all failed)" if failures else ""))
    try:
        server = make_server(store, args.port)
    except OSError as err:
        raise AnnotateError(f"cannot listen on 127.0.0.1:{args.port}: {err.strerror or err}") from err
    with server:
        print(f"sketchify annotate: {server.url}  ({len(store.items)} images, "
              f"{args.mode} mode, annotator {args.annotator}; Ctrl+C to stop)", flush=True)
        if args.open:
            import webbrowser

            webbrowser.open(server.url)
        with contextlib.suppress(KeyboardInterrupt):  # Ctrl+C is how the page is closed
            server.serve_forever()
    print(f"sketchify annotate: stopped; sketches in {config.out / 'sketches'}", flush=True)
    return 3 if failures else 0
