"""The ``sketchify`` command line: one subcommand per pipeline stage.

Each subcommand lives in ``sketchify/commands/<name>.py`` and defines ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``. Those modules only parse and print; the work is
done by the stage packages, which import torch and friends lazily so ``--help`` stays fast.
A subcommand whose module does not exist yet is listed and exits 2 saying it is not built.
A module that sets ``FAST_EXIT = True`` (its work is on disk when ``run`` returns, and it leaves
no child processes) is ended with ``os._exit`` by the console script, skipping the interpreter's
teardown: with torch imported that alone takes ~0.35 s.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import sys
from collections.abc import Sequence

from sketchify import __version__
from sketchify.errors import SketchifyError, UsageError

# (name, module, help shown while the module is not built)
COMMANDS: tuple[tuple[str, str, str], ...] = (
    ("inspect", "sketchify.commands.inspect", "list formats, topics and episodes of recordings"),
    ("relabel", "sketchify.commands.relabel", "recordings -> sketch-goal WebDataset shards"),
    ("preview", "sketchify.commands.preview", "contact sheet of relabelled shards"),
    ("export", "sketchify.commands.export", "relabelled shards -> a LeRobot v3.0 dataset"),
    ("translate", "sketchify.commands.translate", "images -> line sketches with the translator T"),
    ("finetune-gan", "sketchify.commands.finetune_gan", "fine-tune the translator on image/sketch pairs"),
    ("distill", "sketchify.commands.distill", "distil the translator into a small fast student"),
    ("sim", "sketchify.commands.sim", "PyBullet tabletop: record demonstrations, sketch pairs"),
    ("train-policy", "sketchify.commands.train_policy", "train an RT-1-style sketch-conditioned policy"),
    ("eval", "sketchify.commands.eval", "evaluate a policy in the PyBullet tabletop"),
    ("annotate", "sketchify.commands.annotate", "web interface for drawing goal sketches"),
    ("study", "sketchify.commands.study", "the paper's study: three policies, H1-H4 in one report"),
)

log = logging.getLogger("sketchify")


def _not_built(name: str):
    def run(_args: argparse.Namespace) -> int:
        raise UsageError(f"'{name}' is not built yet in sketchify {__version__}")

    return run


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sketchify",
        description="Turn robot demonstrations into sketch-goal training data (RT-Sketch).",
    )
    parser.add_argument("--version", action="version", version=f"sketchify {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module_name, fallback_help in COMMANDS:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as err:
            if err.name != module_name:
                raise
            p = sub.add_parser(name, help=f"{fallback_help} (not built yet)")
            p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
            p.set_defaults(func=_not_built(name))
            continue
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(func=module.run, fast_exit=getattr(module, "FAST_EXIT", False))
    return parser


class _OneLine(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        return f"sketchify: {record.levelname.lower()}: {record.getMessage()}"


def _setup_logging(debug: bool) -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_OneLine())
    log.handlers[:] = [handler]
    log.setLevel(logging.DEBUG if debug else logging.INFO)
    log.propagate = False


def entry() -> None:
    """The console script (and ``python -m sketchify``): ``main``, then exit with its code."""
    code, fast = _run(None)
    if fast:
        logging.shutdown()
        for stream in (sys.stdout, sys.stderr):
            # a reader that went away (`| head`) is nothing left to tell
            with contextlib.suppress(OSError):
                stream.flush()
        os._exit(code)
    sys.exit(code)


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command and return its exit code (never exits)."""
    return _run(argv)[0]


def _run(argv: Sequence[str] | None) -> tuple[int, bool]:
    """(exit code, whether the command ran to its end and may skip the interpreter's teardown)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2, False
    _setup_logging(args.debug)
    try:
        return int(args.func(args) or 0), args.fast_exit
    except UsageError as err:
        if args.debug:
            raise
        print(f"sketchify {args.command}: error: {err}", file=sys.stderr)
        return 2, False
    except SketchifyError as err:
        if args.debug:
            raise
        print(f"sketchify {args.command}: error: {err}", file=sys.stderr)
        return 1, False
    except KeyboardInterrupt:
        print(f"sketchify {args.command}: interrupted", file=sys.stderr)
        return 130, False
    except Exception as err:  # a bug: still one line unless --debug
        if args.debug:
            raise
        print(
            f"sketchify {args.command}: internal error: {type(err).__name__}: {err} "
            "(rerun with --debug for the traceback)",
            file=sys.stderr,
        )
        return 1, False


if __name__ == "__main__":
    entry()
