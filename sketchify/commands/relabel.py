"""``sketchify relabel IN... OUT``: recordings -> sketch-goal WebDataset shards."""

from __future__ import annotations

import argparse
import sys

from sketchify.hardware import PRECISIONS

HELP = "recordings -> sketch-goal WebDataset shards (hindsight goals through T and A)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "paths",
        nargs="+",
        metavar="PATH",
        help="IN... OUT: recordings or directories (searched recursively), then the output directory",
    )
    parser.add_argument("--pipeline", metavar="TOML", help="pipeline config (default: auto-detect)")
    parser.add_argument(
        "--translator",
        metavar="CKPT",
        help="translator checkpoint (.safetensors, or a legacy .pth); default: the bundled one",
    )
    parser.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="worker processes (default: cores / threads); any number gives the same bytes",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of every random draw of A (default: 0)"
    )
    parser.add_argument(
        "--episodes-per-shard",
        type=int,
        metavar="K",
        help="episodes per shard (default: the pipeline's output.episodes_per_shard)",
    )
    parser.add_argument(
        "--goal-mix",
        metavar="MIX",
        help="goal kind weights, e.g. line=0.4,color=0.2,sobel=0.2,image=0.2 (default: the pipeline's)",
    )
    parser.add_argument(
        "--precision",
        choices=PRECISIONS,
        default="auto",
        help="translator precision (auto: bf16 on AMX/AVX512-BF16 CPUs, else fast; fp32: exact)",
    )
    parser.add_argument(
        "--batch-size", type=int, default=8, help="goal frames per translator call, and episodes per unit of work (default: 8)"
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads per worker (default: 1; like --seed it is part of what makes the bytes)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="finish an interrupted run in OUT: keep shards whose sha256 matches the manifest "
        "and whose recordings did not change since",
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="write into an OUT that holds other files (earlier relabel output is replaced)",
    )
    parser.add_argument(
        "--engine",
        choices=("local", "ray"),
        default="local",
        help="where the work runs: local processes, or a Ray cluster (pip install -e \".[ray]\"); "
        "the same bytes either way",
    )
    parser.add_argument(
        "--address",
        metavar="ADDR",
        help="with --engine ray: the cluster to join (auto, or HOST:PORT); default: start a local Ray",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from sketchify.errors import SketchifyError, UsageError
    from sketchify.pipeline import GoalConfig, load_pipeline
    from sketchify.relabel import RelabelConfig, parse_mix, relabel

    if len(args.paths) < 2:
        raise UsageError("give at least one input and the output directory (IN... OUT)")
    *inputs, out = args.paths
    if args.address is not None and args.engine != "ray":
        raise UsageError("--address is for --engine ray")
    pipeline = load_pipeline(args.pipeline)
    if args.goal_mix:
        try:
            goal = GoalConfig(frame=pipeline.goal.frame, mix=parse_mix(args.goal_mix))
        except SketchifyError as err:  # a bad flag value is a usage error (exit 2)
            raise UsageError(str(err)) from None
        pipeline = pipeline.replace(goal=goal)
    config = RelabelConfig(
        inputs=tuple(inputs),
        out=out,
        pipeline=pipeline,
        translator=args.translator,
        workers=args.workers,
        seed=args.seed,
        episodes_per_shard=args.episodes_per_shard,
        precision=args.precision,
        batch_size=args.batch_size,
        threads=args.threads,
        resume=args.resume,
        overwrite=args.overwrite,
        progress=not args.no_progress and sys.stderr.isatty(),
        engine=args.engine,
        address=args.address,
    )
    summary = relabel(config)
    print(summary.line())
    return summary.exit_code
