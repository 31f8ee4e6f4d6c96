"""``sketchify study OUT``: the paper's study on one machine: demonstrations recorded and relabelled
once, RT-Sketch / RT-1-Goal-Image / RT-1 trained with one recipe, H1-H4 evaluated, one report."""

from __future__ import annotations

import argparse
import sys

HELP = "the paper's study: three policies from one recipe, H1-H4 compared in one report"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out", metavar="OUT", help="study folder (rerun the same command to resume)")
    p.add_argument("--size", default="default", choices=("smoke", "default", "full"),
                   help="smoke: every stage in about a minute (numbers mean nothing); default: "
                        "move_near on CPU, >= 60 scenarios per cell (30 per H2 sketch type); "
                        "full: six skills, the GPU recipe (docs/study.md)")
    p.add_argument("--workers", type=int, default=2, help="processes for record, relabel and eval")
    p.add_argument("--seed", type=int, default=0, help="first evaluation scenario seed (>= 0)")
    p.add_argument("--annotate", default=None, metavar="DIR",
                   help="a `sketchify annotate` folder: its hand-drawn sketches join H2")
    p.add_argument("--translator", default=None, metavar="CKPT",
                   help="translator T for relabel and eval (default: the bundled one)")


def run(args: argparse.Namespace) -> int:
    from sketchify.study import SIZES, StudyConfig
    from sketchify.study.run import run_study

    cfg = StudyConfig(out=args.out, size=SIZES[args.size], workers=args.workers, eval_seed=args.seed,
                      annotate=args.annotate, translator=args.translator)
    study = run_study(cfg, log=lambda line: print(line, file=sys.stderr, flush=True))
    from sketchify.study.report import verdict_line

    for r in study["comparisons"]:  # the headline metrics; report.md has them all
        if r["metric"] in ("success", "final_rmse_px"):
            print(f"{r['hypothesis']} {r['skill']}/{r['variant']}: {verdict_line(r)}")
    print(f"report.md, study.json, plots and strips written to {args.out} "
          f"({study['total_minutes']:.1f} min)")
    return 0
