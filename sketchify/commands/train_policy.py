"""``sketchify train-policy``: behavioural cloning of an RT-1-style policy on relabel shards.

Multi-GPU: ``torchrun --nproc_per_node N -m sketchify train-policy ... --device cuda`` (DDP; gloo
on CPU). Only rank 0 prints and writes.
"""

from __future__ import annotations

import argparse
import logging
import os

from sketchify.errors import UsageError

HELP = "train an RT-1-style sketch-conditioned policy on relabel shards"
log = logging.getLogger("sketchify")

RT1_ACTION_DIM = 11  # RT-1's layout (arm 7, base 3, mode 1): the dry-run default without shards


def _view(text: str) -> tuple[float, float, float]:
    try:
        x0, y0, side = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--view {text!r}: expected X0,Y0,SIDE, e.g. 0.2,0.2,0.75") from None
    return (x0, y0, side)


def _cameras(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(","))
    if not all(names):
        raise argparse.ArgumentTypeError(f"--cameras {text!r}: expected NAME[,NAME...] or all")
    return names


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--shards", nargs="+", metavar="DIR", default=[],
                   help="relabel output directories (or shard .tar files)")
    p.add_argument("--out", metavar="DIR", help="run directory: checkpoints, metrics.jsonl, loss.png")
    p.add_argument("--preset", choices=("tiny", "sim", "small", "rt1"), default="tiny",
                   help="model size: tiny (64px, CI), sim (tiny + 2-frame history, 4-step action "
                        "chunks, coordinate channels: the CPU sim recipe), small (128px), "
                        "rt1 (300px, B3, ~35M params)")
    p.add_argument("--goal", choices=("sketch", "image", "language"), default="sketch",
                   help="goal modality: sketch (RT-Sketch), image (RT-Goal-Image), language (RT-1)")
    p.add_argument("--image-size", type=int, default=0, help="square input size (0: the preset's)")
    p.add_argument("--history", type=int, default=0, help="frames per window, D (0: the preset's, 6)")
    p.add_argument("--chunk", type=int, default=0,
                   help="action chunking: actions predicted per step, ensembled at inference "
                        "(0: the preset's, 1 = RT-1)")
    p.add_argument("--state", action="store_true",
                   help="also feed the robot state (the shards' state.npy, e.g. joint positions) "
                        "to the policy, one token per frame; eval then passes the sim's joint state")
    p.add_argument("--crop-scale", type=float, default=0.0,
                   help="side of RT-1's random training crop, relative (0: the preset's, 0.95; 1: no crop, "
                        "so a fixed camera's pixel positions keep their meaning)")
    p.add_argument("--view", type=_view, default=(), metavar="X0,Y0,SIDE",
                   help="the square of the camera image the policy looks at, relative to the image "
                        "(default: all of it); e.g. a fixed camera's workspace. With several "
                        "--cameras it applies to the goal camera only; the others are seen whole")
    p.add_argument("--cameras", type=_cameras, default=(), metavar="NAME[,NAME...]",
                   help="the shards' cameras the policy sees (relabel's [source] image_topics, named as "
                        "in obs.<camera>.NNNN.jpg), or 'all'; each camera's frame is tokenised as one "
                        "camera's, plus a learned camera embedding. Must include the goal camera "
                        "(default: the goal camera alone, as a one-camera policy)")
    p.add_argument("--output-stride", type=int, default=0, choices=(0, 8, 16, 32),
                   help="EfficientNet's total stride (0: the preset's; RT-1's is 32): 16 or 8 keep a "
                        "larger feature map for small images, at more compute")
    p.add_argument("--keypoints", type=int, default=-1, metavar="K",
                   help="K spatial-softmax keypoints of the 1/8-scale (--keypoint-stride) features as one more token per "
                        "frame (-1: the preset's; 0: none): where things are, finer than the tokens' map")
    p.add_argument("--keypoint-stride", type=int, default=0, choices=(0, 4, 8, 16),
                   help="the scale of the keypoints' feature map (0: the preset's, 8): 4 is 2x finer")
    p.add_argument("--label-sigma", type=float, default=0.0, metavar="BINS",
                   help="HL-Gauss target std in bins for continuous action dims (0: RT-1's one-hot "
                        "cross-entropy)")
    p.add_argument("--ema", type=float, default=0.0, metavar="DECAY",
                   help="keep an exponential moving average of the weights with this decay (e.g. "
                        "0.999) and save it as policy.safetensors (0: off)")
    p.add_argument("--shift-px", type=int, default=0, metavar="PX",
                   help="DrQ random shift: pad each window by PX pixels and cut it back at a random "
                        "offset, frames and goal alike (0: off)")
    p.add_argument("--cache-mb", type=int, default=1024,
                   help="decoded frames kept in memory per data worker, MB (0: decode every window)")
    p.add_argument("--steps", type=int, default=1000, help="total optimizer steps of the run")
    p.add_argument("--batch-size", type=int, default=0, help="windows per step and rank (0: preset's)")
    p.add_argument("--lr", type=float, default=0.0, help="peak AdamW learning rate (0: preset's)")
    p.add_argument("--weight-decay", type=float, default=0.01, help="AdamW weight decay")
    p.add_argument("--warmup-steps", type=int, default=-1, help="linear warmup steps (-1: 5%% of --steps)")
    p.add_argument("--grad-clip", type=float, default=1.0, help="gradient norm clipping")
    p.add_argument("--precision", choices=("auto", "bf16", "fp32"), default="auto",
                   help="autocast: auto = bf16 on CUDA and on CPUs with AMX/AVX512-BF16, else fp32 "
                        "(the same decision as translate and relabel)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="where to train")
    p.add_argument("--workers", type=int, default=-1, help="DataLoader workers (-1: 0 on CPU, 4 on CUDA)")
    p.add_argument("--shuffle-buffer", type=int, default=512, help="(episode, step) references in the shuffle buffer; windows are decoded after it")
    p.add_argument("--seed", type=int, default=0, help="seed of the weights and the data order")
    p.add_argument("--checkpoint-every", type=int, default=500, help="steps between checkpoints")
    p.add_argument("--log-every", type=int, default=1, help="steps between metrics.jsonl rows")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its last checkpoint (its stored config; "
                        "--steps (which re-spans the cosine schedule), --device, --workers, "
                        "--checkpoint-every, --log-every may change)")
    p.add_argument("--dry-run", action="store_true",
                   help="build the model, print a summary ending with 'parameters: N', exit")


def run(args: argparse.Namespace) -> int:

    from sketchify.policy import TrainConfig, train

    if args.dry_run:
        return _dry_run(args)
    if not args.out:
        raise UsageError("--out DIR is required (or --dry-run)")
    if not args.shards and not args.resume:
        raise UsageError("--shards DIR... is required (the relabel output)")
    cfg = config_from_args(args, TrainConfig)
    main = int(os.environ.get("RANK", "0")) == 0
    bars = []  # opened at the first step, so that a bad input fails before any progress bar

    def on_step(step: int, row: dict | None) -> None:
        if not main:
            return
        if not bars:
            bars.append(_progress(args.steps))
        if row is not None:
            bars[0].set_postfix(loss=f"{row['loss']:.3f}", acc=f"{row['accuracy']:.2f}", refresh=False)
        bars[0].update(step - bars[0].n)  # redraws at the bar's own interval, not every step

    try:
        result = train(cfg, resume=args.resume, on_step=on_step)
    finally:
        for bar in bars:
            bar.close()
    if main and result.rows:
        first, last = result.rows[0], result.rows[-1]
        print(f"trained to step {result.step}: loss {first['loss']:.4f} (step {first['step']}) -> "
              f"{last['loss']:.4f}, action-token accuracy {last['accuracy']:.3f}; "
              f"checkpoint {result.out / 'policy.safetensors'}")
    return 0


def config_from_args(args: argparse.Namespace, cls: type):
    """The frozen config ``cls`` from the parsed flags: every field of it is a flag of the same
    name (``--batch-size`` -> ``batch_size``), so a new field needs a flag and nothing else."""
    import dataclasses

    values = vars(args)
    fields = {f.name for f in dataclasses.fields(cls)}
    missing = sorted(fields - set(values))
    if missing:  # a field without its flag: a programming error, caught by the CLI's tests
        raise TypeError(f"{cls.__name__} fields without a command-line flag: {', '.join(missing)}")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items() if k in fields})


def _progress(total: int):
    from sketchify.progress import bar

    return bar(total, "train-policy", "step")


def _dry_run(args: argparse.Namespace) -> int:
    from sketchify.policy.summary import model_summary

    action_dim, source = RT1_ACTION_DIM, "RT-1's layout (no --shards given)"
    if args.shards:
        from sketchify.policy.data import action_statistics, find_shards

        actions, _ = action_statistics(find_shards(args.shards))
        action_dim, source = actions.shape[1], "the shards"
    print(model_summary(args.preset, args.goal, action_dim, source))
    return 0
