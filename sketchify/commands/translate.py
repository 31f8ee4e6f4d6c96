"""``sketchify translate IMAGE... --out DIR``: line sketches with the translator T.

Parses its arguments into a ``TranslateFiles`` config and calls ``translate_files``
(``sketchify/translate/files.py``: the PNG provenance, ``--resume`` and ``failures.jsonl``), then
prints one summary line; an input that fails is one line on stderr and the exit code is 3.
``--export OUT.safetensors`` converts ``--translator`` (ours, PhotoSketch's ``latest_net_G.pth``
or a pix2pix generator) to our checkpoint format.
"""

from __future__ import annotations

import argparse
import sys

from sketchify.hardware import PRECISIONS
from sketchify.translate.backends import BACKENDS

HELP = "images -> line sketches with the translator T (pix2pix / PhotoSketch)"
FAST_EXIT = True  # every sketch is fsynced when run returns; no children (see cli.py)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "images", nargs="*", metavar="IMAGE", help="image files, or directories of them"
    )
    parser.add_argument("--out", metavar="DIR", help="where to write <stem>.png sketches")
    parser.add_argument(
        "--translator",
        metavar="CKPT",
        default=None,
        help="translator checkpoint: ours (.safetensors), PhotoSketch's latest_net_G.pth or a "
        "pix2pix generator .pth (default: the bundled one)",
    )
    parser.add_argument(
        "--precision",
        choices=PRECISIONS,
        default="auto",
        help="fp32: exact, conv for conv as PhotoSketch; fast: fp32 with Winograd F(8x8,3x3) "
        "convs (within a gray level of fp32); auto: bf16 on CUDA and on CPUs with "
        "AMX/AVX512-BF16, else fast -- the decision relabel, finetune-gan and train-policy make "
        "(default auto)",
    )
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default="auto",
        help="what runs the network: native (precision fast on CPU, ResNet generators: the "
        "torch-free engine on native kernels; an error where it cannot run), torch (plain "
        "torch, the reference), auto (native where it runs, else torch with the native kernels "
        "where they help); each sketch's provenance names the kernels that ran (default auto)",
    )
    parser.add_argument(
        "--resize",
        choices=("bicubic", "bicubic-pillow12"),
        default=None,
        help="PIL-exact bicubic resampling as Pillow >= 13 runs it, or as Pillow 4-12 do "
        "(PhotoSketch pins 5.0.0); they differ only for strong vertical shrinks "
        "(default: the checkpoint's, bicubic)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="skip inputs whose sketch in --out was made by this same translator, precision and "
        "preprocessing (read from the sketch's PNG text); others are made again",
    )
    parser.add_argument("--batch-size", type=int, default=8, help="images per batch (default 8)")
    parser.add_argument(
        "--threads", type=int, default=None, help="torch CPU threads (default: all cores)"
    )
    parser.add_argument(
        "--device", default="cpu", help="torch device, e.g. cpu or cuda (default cpu)"
    )
    parser.add_argument(
        "--export",
        metavar="OUT.safetensors",
        default=None,
        help="write --translator converted to a sketchify .safetensors checkpoint",
    )


def run(args: argparse.Namespace) -> int:
    from sketchify.errors import UsageError

    if args.batch_size < 1:
        raise UsageError(f"--batch-size {args.batch_size}: must be at least 1")
    if args.threads is not None and args.threads < 1:
        raise UsageError(f"--threads {args.threads}: must be at least 1")
    if args.export:
        if not args.translator:
            raise UsageError("--export needs --translator IN (the checkpoint to convert)")
        _export(args.translator, args.export)
        if not args.images:
            return 0
    if not args.images:
        raise UsageError("no IMAGE given")
    if not args.out:
        raise UsageError("--out DIR is required to translate images")
    return _translate(args)


def _export(src: str, out: str) -> None:
    from sketchify.translate.checkpoints import export_translator, load_translator

    path = export_translator(src, out)
    ckpt = load_translator(path)
    g = ckpt.generator
    print(
        f"{path}: {g.arch}, ngf {g.ngf}, norm {g.norm}, {g.input_nc}->{g.output_nc} channels "
        f"(sha256 {ckpt.sha256[:12]})"
    )


def _translate(args: argparse.Namespace) -> int:
    from sketchify.translate.files import TranslateFiles, translate_files

    run = TranslateFiles(
        inputs=tuple(args.images),
        out=args.out,
        translator=args.translator,
        precision=args.precision,
        backend=args.backend,
        resize=args.resize,
        resume=args.resume,
        batch_size=args.batch_size,
        threads=args.threads,
        device=args.device,
    )
    result = translate_files(run, on_error=_report)
    kept = f", {result.kept} already there" if result.kept else ""
    ran = result.precision
    if ran == "fast":
        ran += ", " + _KERNELS.get(result.kernels, result.kernels)
    failed = result.failed
    print(
        f"{result.out}: {result.written} sketches{kept} ({ran}, translator {result.sha256[:12]})"
        + (f"; {len(failed)} inputs failed" if failed else "")
    )
    return 3 if failed else 0


_KERNELS = {"engine": "native engine", "native": "native trunk", "torch": "torch kernels"}


def _report(path: str, reason: str) -> None:
    print(f"sketchify translate: error: {path}: {reason}", file=sys.stderr)
