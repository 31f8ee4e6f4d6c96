"""``sketchify distill --teacher CKPT --images DIR... | --recordings IN... --out DIR``: a small,
fast translator trained on the teacher's own sketches of the user's frames (see
``sketchify/translate/distill.py``)."""

from __future__ import annotations

import argparse

from sketchify.hardware import PRECISIONS

HELP = "distil the translator into a small fast student trained on its sketches"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_argument_group("data (one of)")
    src.add_argument("--images", nargs="+", metavar="DIR", default=(),
                     help="image files or folders of them (searched recursively)")
    src.add_argument("--recordings", nargs="+", metavar="IN", default=(),
                     help="recordings or folders of them (MCAP, ROS 1/2 bags, LeRobot)")
    src.add_argument("--frame-stride", type=int, default=10,
                     help="of recordings: every n-th frame (default 10)")
    src.add_argument("--max-frames", type=int, default=4000, help="at most this many (default 4000)")
    src.add_argument("--heldout-fraction", type=float, default=0.1,
                     help="share of frames held out for scoring, by name hash (default 0.1)")

    net = parser.add_argument_group("networks")
    net.add_argument("--teacher", required=True, metavar="CKPT",
                     help="the translator to imitate: ours (.safetensors) or a PhotoSketch/pix2pix .pth")
    # distill.STUDENT_DEFAULT, spelled out: the parser must not import torch
    net.add_argument("--student", default="resnet_6blocks:16", metavar="ARCH[:NGF]",
                     help="student generator (default resnet_6blocks:16)")
    net.add_argument("--norm", choices=("instance", "batch", "none"), default="instance",
                     help="student normalization (default instance: per image, as inference runs)")

    train = parser.add_argument_group("training")
    train.add_argument("--out", required=True, metavar="DIR",
                       help="student.safetensors, metrics.jsonl, loss_curve.png, samples.png")
    train.add_argument("--steps", type=int, default=2000, help="optimizer steps (default 2000)")
    train.add_argument("--batch-size", type=int, default=4, help="crops per step (default 4)")
    train.add_argument("--crop", type=int, default=128,
                       help="training crop side, a multiple of 4; 0: whole frames (default 128)")
    train.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (default 1e-3)")
    train.add_argument("--stroke-weight", type=float, default=4.0,
                       help="extra L1 weight of the teacher's stroke pixels (default 4)")
    train.add_argument("--eval-every", type=int, default=500, help="steps between held-out scores")
    train.add_argument("--seed", type=int, default=0, help="seed of weights, sampling and crops")
    train.add_argument("--precision", choices=PRECISIONS, default="auto",
                       help="of the teacher's labels and the scoring (training: fp32 or bf16 "
                            "autocast, the same auto decision)")
    train.add_argument("--threads", type=int, help="torch CPU threads (default: all cores)")


def run(args: argparse.Namespace) -> int:
    from sketchify.errors import ConfigError, UsageError
    from sketchify.translate.distill import DistillConfig, distill

    try:
        cfg = DistillConfig(
            teacher=args.teacher, out=args.out, images=tuple(args.images),
            recordings=tuple(args.recordings), student=args.student, norm=args.norm,
            steps=args.steps, batch_size=args.batch_size, crop=args.crop, lr=args.lr,
            stroke_weight=args.stroke_weight, heldout_fraction=args.heldout_fraction,
            frame_stride=args.frame_stride, max_frames=args.max_frames,
            eval_every=args.eval_every, seed=args.seed, precision=args.precision,
            threads=args.threads,
        )  # fmt: skip
    except ConfigError as err:
        raise UsageError(str(err)) from err
    result = distill(cfg, progress=True)
    first, final = result.rows[0], result.final
    print(
        f"{result.student}: held-out F-score vs teacher {first['heldout_fscore']:.3f} -> "
        f"{final['heldout_fscore']:.3f} ({final['timed_images']} frames), "
        f"{final['speedup']:.2f}x the teacher's speed ({final['precision']})"
    )
    return 0
