"""``sketchify eval``: a policy (or a baseline) in the PyBullet tabletop, the paper's H1-H4, or
offline on held-out shards (``--shards``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sketchify.errors import UsageError

HELP = "evaluate a policy in the PyBullet tabletop (H1-H4) or offline on shards"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--policy", required=True, metavar="CKPT|expert|noop|random",
                   help="a policy.safetensors, or a baseline: expert (upper bound), noop, random")
    p.add_argument("--suite", default="h1", help="h1, h2, h3, h4, a comma list, or all (default h1)")
    p.add_argument("--skills", default=None, help="comma-separated skills (default: the suite's)")
    p.add_argument("--episodes", type=int, default=5,
                   help="scenarios per skill and variant (default 5; the paper used 15)")
    p.add_argument("--goal-style", default=None, metavar="STYLE|DIR",
                   help="line, color, sobel, freehand, image, language, or a folder of sketches "
                        "(DIR/sketches/<scenario>_NN.png); default: line / image / language by "
                        "the policy's goal modality")
    p.add_argument("--translator", default=None, metavar="CKPT",
                   help="translator T for line and colour sketches (default: the bundled one)")
    p.add_argument("--baseline-policy", nargs="+", default=[], metavar="CKPT",
                   help="more checkpoints on the same scenarios (H3: an image policy, H4: a "
                        "language policy; H1 runs them all)")
    p.add_argument("--no-baselines", action="store_true",
                   help="with a checkpoint, do not also run expert, noop and random")
    p.add_argument("--workers", type=int, default=1, help="worker processes (results do not depend on it)")
    p.add_argument("--seed", type=int, default=0,
                   help="first scenario seed (>= 0: negative ones reach sim record's training "
                        "scenes); seeds every random draw")
    p.add_argument("--image-size", type=int, default=None,
                   help="camera frame side in pixels (default: the size the checkpoint was "
                        "trained on, else 128)")
    p.add_argument("--max-steps", type=int, default=0,
                   help="step limit per episode (0: max(2 x the expert's steps, 40), at most 100)")
    p.add_argument("--threads", type=int, default=1, help="torch threads per worker (part of the result)")
    p.add_argument("--readout", choices=("mode", "mean"), default="mode",
                   help="a checkpoint's action from its token distribution: mode (RT-1's most likely token) "
                        "or mean (the expected bin within a few bins of the mode)")
    p.add_argument("--ensemble-decay", type=float, default=0.5, metavar="M",
                   help="a chunked policy's temporal ensemble: the chunk predicted k steps ago weighs "
                        "exp(-M k) (default 0.5; larger: the newest prediction dominates)")
    p.add_argument("--no-strips", action="store_true", help="do not write rollout strips")
    p.add_argument("--shards", nargs="+", default=None, metavar="OUT",
                   help="offline evaluation on held-out relabel shards instead of the simulator")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--resume", action="store_true", help="reuse the finished episodes of an interrupted run")


def _csv(text: str | None) -> tuple[str, ...] | None:
    if text is None:
        return None
    items = tuple(s.strip() for s in text.split(",") if s.strip())
    if not items:
        raise UsageError(f"empty list {text!r}")
    return items


def _suites(text: str) -> tuple[str, ...]:
    from sketchify.eval.config import SUITES

    return SUITES if text == "all" else _csv(text) or ()


def _offline(args: argparse.Namespace) -> int:
    import json

    from sketchify.atomic import atomic_write_bytes

    try:
        from sketchify.eval.offline import evaluate_offline
    except ModuleNotFoundError as err:
        if err.name != "sketchify.eval.offline":
            raise
        raise UsageError("--shards: offline evaluation is not built yet in this version") from None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with _bar() as bar:
        metrics = evaluate_offline(Path(args.policy), [Path(s) for s in args.shards], args.seed, bar)
    atomic_write_bytes(out / "metrics.json", (json.dumps(metrics, indent=1) + "\n").encode())
    print(f"offline metrics written to {out / 'metrics.json'}")
    return 3 if any(e["error"] for e in metrics["episodes"]) else 0  # 3: some episodes failed


def _bar():
    from sketchify.progress import bar

    return bar(0, "eval", "episode")


def run(args: argparse.Namespace) -> int:
    if args.shards is not None:
        return _offline(args)
    from sketchify.eval.config import EvalConfig
    from sketchify.eval.evaluate import evaluate, prepare
    from sketchify.eval.report import summary_table

    skills = _csv(args.skills)
    cfg = EvalConfig(
        policy=args.policy, suites=_suites(args.suite), skills=skills, episodes=args.episodes,
        goal_style=args.goal_style, translator=args.translator,
        baseline_policies=tuple(args.baseline_policy),
        baselines=not args.no_baselines, seed=args.seed, image_size=args.image_size,
        max_steps=args.max_steps, threads=args.threads, readout=args.readout,
        ensemble_decay=args.ensemble_decay, strips=not args.no_strips, workers=args.workers,
    )
    prepared = prepare(cfg)  # bad input fails here, before the progress bar and any simulation
    with _bar() as bar:
        outcome = evaluate(cfg, Path(args.out), resume=args.resume, progress=bar, prepared=prepared)
    print(summary_table(outcome.metrics))
    print(f"metrics.json, report.md, plots and strips written to {outcome.out}")
    if outcome.failed:
        print(f"sketchify eval: {outcome.failed} episode(s) failed (reasons in metrics.json)",
              file=sys.stderr)
        return 3
    return 0
