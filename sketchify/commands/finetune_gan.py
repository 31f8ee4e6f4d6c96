"""``sketchify finetune-gan --data DIR... --out DIR``: fine-tune the translator on paired data."""

from __future__ import annotations

import argparse

HELP = "fine-tune the translator on image/sketch pairs"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    data = parser.add_argument_group("data")
    data.add_argument(
        "--data", nargs="+", required=True, metavar="DIR[:WEIGHT]",
        help="paired folders: images/ + sketches/ (robot layout) or image/ + sketch-rendered/width-5/ "
             "(Contour Drawing Dataset layout); WEIGHT multiplies how often its pairs are drawn (default 1)",
    )  # fmt: skip
    data.add_argument("--load-size", type=int, default=286, help="resize images and sketches to this square before cropping")
    data.add_argument("--fine-size", type=int, default=256, help="training crop size (and the translator's input size)")
    data.add_argument("--max-rotate", type=float, default=15.0, help="largest random rotation, degrees")
    data.add_argument("--no-flip", action="store_true", help="no random horizontal flips")
    data.add_argument("--color-jitter", type=float, default=0.02, help="brightness/contrast/saturation/hue jitter of the image")
    data.add_argument("--heldout-fraction", type=float, default=0.1, help="share of pairs held out (by name hash) for scoring")
    data.add_argument("--heldout-max", type=int, default=64, help="score at most this many held-out pairs per checkpoint")

    model = parser.add_argument_group("networks")
    model.add_argument("--init", metavar="CKPT", help="start from this generator: ours (.safetensors) or PhotoSketch/pix2pix latest_net_G.pth")
    model.add_argument("--arch", choices=("resnet_9blocks", "resnet_6blocks", "unet_256", "unet_128"),
                       help="generator (default: --init's, else resnet_9blocks)")
    model.add_argument("--ngf", type=int, help="generator width (default: --init's, else 64)")
    model.add_argument("--norm", choices=("batch", "instance", "none"), help="normalization (default: --init's, else batch)")
    model.add_argument("--dropout", action="store_true", help="Dropout(0.5) in the generator's blocks while training")
    model.add_argument("--netD", choices=("global_np", "global", "patch"), default="global_np",
                       help="discriminator: PhotoSketch's global ones (256 input only) or the 70x70 PatchGAN")
    model.add_argument("--ndf", type=int, default=64, help="discriminator width")
    model.add_argument("--n-layers-D", type=int, default=3, help="PatchGAN depth (3: 70x70 patches)")

    train = parser.add_argument_group("training")
    train.add_argument("--out", required=True, metavar="DIR", help="run folder: checkpoints, metrics.jsonl, samples, translator.safetensors")
    train.add_argument("--steps", type=int, default=2000, help="optimizer steps in all")
    train.add_argument("--batch-size", type=int, default=2, help="images per step")
    train.add_argument("--gan-mode", choices=("vanilla", "lsgan"), default="vanilla", help="adversarial loss")
    train.add_argument("--lambda-l1", type=float, default=200.0, help="weight of the min-over-references L1 term")
    train.add_argument("--lr", type=float, default=2e-4, help="Adam learning rate of both networks")
    train.add_argument("--beta1", type=float, default=0.5, help="Adam beta1")
    train.add_argument("--decay-start", type=int, help="step where the linear decay of the lr to 0 begins (default: steps/2)")
    train.add_argument("--checkpoint-every", type=int, default=500, help="steps between checkpoints and held-out scores")
    train.add_argument("--keep-checkpoints", type=int, default=3, help="how many checkpoints to keep")
    train.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out, exactly")
    train.add_argument("--seed", type=int, default=0, help="seed of initialization, sampling and augmentation")
    train.add_argument("--precision", choices=("fp32", "bf16", "auto"), default="fp32",
                       help="autocast: bf16, or auto (bf16 on CUDA and on CPUs with AMX/avx512_bf16: "
                            "the decision translate, relabel and train-policy make)")
    train.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda")
    train.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from sketchify.errors import ConfigError, UsageError
    from sketchify.translate.data import DataSource
    from sketchify.translate.finetune import FinetuneConfig, finetune

    try:
        cfg = FinetuneConfig(
            data=tuple(DataSource.parse(d) for d in args.data), out=Path(args.out),
            init=Path(args.init) if args.init else None, arch=args.arch, ngf=args.ngf, norm=args.norm,
            use_dropout=args.dropout, netD=args.netD, ndf=args.ndf, n_layers_D=args.n_layers_D,
            gan_mode=args.gan_mode, lambda_l1=args.lambda_l1, steps=args.steps,
            batch_size=args.batch_size, lr=args.lr, beta1=args.beta1, decay_start=args.decay_start,
            load_size=args.load_size, fine_size=args.fine_size, max_rotate_deg=args.max_rotate,
            flip=not args.no_flip, color_jitter=args.color_jitter,
            heldout_fraction=args.heldout_fraction, heldout_max=args.heldout_max,
            checkpoint_every=args.checkpoint_every, keep_checkpoints=args.keep_checkpoints,
            seed=args.seed, precision=args.precision, device=args.device, num_threads=args.threads,
        )  # fmt: skip
    except ConfigError as err:
        raise UsageError(str(err)) from err
    result = finetune(cfg, resume=args.resume, progress=True)
    last = result.metrics[-1] if result.metrics else {}
    first = result.metrics[0] if result.metrics else {}
    print(f"{result.translator}  step {result.step}  held-out L1 {_fmt(first.get('heldout_l1'))} -> "
          f"{_fmt(last.get('heldout_l1'))}  F-score {_fmt(first.get('heldout_fscore'))} -> "
          f"{_fmt(last.get('heldout_fscore'))}")
    return 0


def _fmt(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.4f}"
