"""Translator T throughput: PhotoSketch's naive loop vs ours, against the machine's matmul rate.

All figures come from one run on the same images and weights:

1. naive, the "PhotoSketch loop": PhotoSketch's test loop rebuilt from OUR generator
   (``generators.py``, the upstream module tree) and OUR PIL-exact resampler (``resample.py``), not
   PhotoSketch's code: image by image on decoded images, PIL-bicubic resize, ToTensor/Normalize,
   the generator in train mode (never ``.eval()``), batch 1, fp32, eager, NCHW, all cores as
   intra-op threads, truncation to uint8, resize back (no file I/O: that only flatters us).
   One warm-up image first; it runs before and after ours, and the two runs are averaged, so a
   change of load on a shared machine does not favour either side;
2. ours, in process, at each precision (``Translator.translate`` on decoded images, resizes
   included): ``fast`` (fp32 with Winograd 3x3 convs, what ``auto`` picks on CPUs without native
   bf16), ``fp32`` (exact) and ``bf16``, image-by-image forward (the CPU default; ``--batched``
   adds whole-batch forward rows); where bf16 is emulated it runs on ``--bf16-images`` only;
3. the machine's fp32 and bf16 matmul TFLOP/s (4096^2 @ 4096^2) and our model FLOP/s as a share
   of it (FLOPs per image counted by ``torch.utils.flop_counter``);
4. ``sketchify translate`` as a whole process (interpreter start, torch import, checkpoint load,
   decode, write) on the same files, against the naive loop's in-process time, at
   ``--process-precision`` (default auto: bf16 on AMX/AVX512-BF16, else fast; ``fast`` times, on a
   CPU with native bf16, the path CPUs without it get);
5. gray-level differences against the naive loop (and bf16 against ours fp32).

    python benchmarks/translator_bench.py --precisions fast   # 64 images of 480x640
    python benchmarks/translator_bench.py --images 64 --size 256x256 --precisions fast \
        --process-precision fast --single-thread 8            # the issue's size, the fp32 path
    python benchmarks/translator_bench.py --images 4 --load-size 64 --ngf 8   # quick smoke run
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from sketchify.hardware import cpu_features
from sketchify.translate.backends.engine import supports
from sketchify.translate.checkpoints import (
    PreprocessConfig,
    TranslatorCheckpoint,
    load_translator,
    save_translator,
)
from sketchify.translate.generators import GeneratorConfig, build_generator
from sketchify.translate.resample import resize_bicubic
from sketchify.translate.translator import Translator, available_cores


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--images", type=int, default=64, help="images per measurement (default 64)")
    p.add_argument("--size", default="480x640", help="input image HxW (default 480x640)")
    p.add_argument("--translator", default=None, help="checkpoint (default: random resnet_9blocks)")
    p.add_argument("--ngf", type=int, default=64, help="ngf of the random generator (default 64)")
    p.add_argument("--load-size", type=int, default=256, help="load size of the random one (256)")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: all cores)")
    p.add_argument("--batch-size", type=int, default=8, help="our batch size (default 8)")
    p.add_argument("--skip-process", action="store_true", help="skip the whole-process timing")
    p.add_argument(
        "--precisions", default="fast,fp32,bf16", help="ours at these (default fast,fp32,bf16)"
    )
    p.add_argument(
        "--process-precision",
        default="auto",
        help="--precision of the whole-process run (default auto; fast shows, on a CPU with "
        "native bf16, what CPUs without it get)",
    )
    p.add_argument("--batched", action="store_true", help="also time whole-batch forwards")
    p.add_argument(
        "--bf16-images",
        type=int,
        default=4,
        help="images for bf16 where it is emulated (no AMX/AVX512-BF16; default 4)",
    )
    p.add_argument("--matmul-size", type=int, default=4096, help="matmul side (default 4096)")
    p.add_argument(
        "--single-thread",
        type=int,
        default=0,
        metavar="N",
        help="also time naive and ours on one thread each on N images (default: skip)",
    )
    return p.parse_args()


def scenes(n: int, h: int, w: int) -> list[np.ndarray]:
    """Tabletop-like pictures: a gradient table and a few solid objects with shading."""
    rng = np.random.default_rng(0)
    out = []
    for _ in range(n):
        yy = np.linspace(0, 1, h)[:, None, None]
        img = (np.array([170, 150, 120]) * (0.7 + 0.3 * yy) + rng.normal(0, 4, (h, w, 3))).clip(
            0, 255
        )
        img = np.ascontiguousarray(img.astype(np.uint8))
        for _ in range(int(rng.integers(3, 7))):
            color = tuple(int(c) for c in rng.integers(0, 255, 3))
            cx, cy = int(rng.integers(0, w)), int(rng.integers(h // 3, h))
            r = int(rng.integers(h // 20, h // 6))
            if rng.random() < 0.5:
                cv2.circle(img, (cx, cy), r, color, -1, cv2.LINE_AA)
            else:
                cv2.rectangle(img, (cx - r, cy - r), (cx + r, cy + r // 2), color, -1, cv2.LINE_AA)
        out.append(img)
    return out


def make_checkpoint(args: argparse.Namespace, workdir: Path) -> Path:
    if args.translator:
        return Path(args.translator)
    cfg = GeneratorConfig("resnet_9blocks", args.ngf, "batch", 3, 1)
    torch.manual_seed(0)
    net = build_generator(cfg)
    for m in net.modules():  # torch's default init: outputs with structure, unlike N(0, 0.02)
        if isinstance(m, torch.nn.Conv2d | torch.nn.ConvTranspose2d):
            m.reset_parameters()
    path = workdir / "bench.safetensors"
    save_translator(
        path,
        net,
        cfg,
        preprocess=PreprocessConfig(load_size=args.load_size),
        training={"note": "random weights for benchmarking"},
    )
    return path


def matmul_tflops(dtype: torch.dtype, n: int) -> float:
    probe = torch.randn(256, 256).to(dtype)
    torch.mm(probe, probe)  # library start-up
    t0 = time.perf_counter()
    torch.mm(probe, probe)
    if time.perf_counter() - t0 > 0.005:  # emulated (bf16 without AMX): keep each product short
        n = min(n, 512)
    a = torch.randn(n, n).to(dtype)
    b = torch.randn(n, n).to(dtype)
    torch.mm(a, b)  # warm-up (oneDNN / BLAS kernel selection)
    reps, t0 = 0, time.perf_counter()
    while reps < 3 or time.perf_counter() - t0 < 2.0:
        torch.mm(a, b)
        reps += 1
    return 2 * n**3 * reps / (time.perf_counter() - t0) / 1e12


def flops_per_image(ckpt: TranslatorCheckpoint) -> float:
    from torch.utils.flop_counter import FlopCounterMode

    net = ckpt.build().train()
    s = ckpt.preprocess.load_size
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        net(torch.zeros(1, ckpt.generator.input_nc, s, s))
    return float(counter.get_total_flops())


def naive_loop(ckpt: TranslatorCheckpoint, images: list[np.ndarray], threads: int) -> tuple[float, list]:
    """PhotoSketch test_pretrained.py, image by image on decoded images; (seconds, sketches)."""
    net = ckpt.build()  # upstream structure, real BatchNorm2d
    net.train()  # PhotoSketch never calls .eval(): per-image statistics
    s = ckpt.preprocess.load_size
    torch.set_num_threads(threads)

    def one(rgb: np.ndarray) -> np.ndarray:
        x = torch.from_numpy(resize_bicubic(rgb, s, s)).permute(2, 0, 1).contiguous()
        x = x.float().div(255).sub(0.5).div(0.5)[None]
        with torch.no_grad():
            y = net(x)
        sketch = ((y[0][0].numpy() + 1) / 2.0 * 255.0).astype(np.uint8)
        return resize_bicubic(sketch, rgb.shape[1], rgb.shape[0])

    one(images[0])  # warm-up: oneDNN primitive creation
    t0 = time.perf_counter()
    results = [one(rgb) for rgb in images]
    return time.perf_counter() - t0, results


def ours(ckpt, images, precision, batch_size, threads, per_image) -> tuple[float, list]:
    tr = Translator(
        ckpt,
        precision=precision,
        batch_size=batch_size,
        num_threads=threads,
        per_image_forward=per_image,
    )
    tr.translate(images[:1])  # warm-up: oneDNN primitive creation
    t0 = time.perf_counter()
    out = tr.translate(images)
    return time.perf_counter() - t0, out


def whole_process(ckpt_path: Path, files: list[Path], out: Path, precision: str, threads) -> float:
    cmd = [
        sys.executable,
        "-m",
        "sketchify",
        "translate",
        *map(str, files),
        "--out",
        str(out),
        "--translator",
        str(ckpt_path),
        "--precision",
        precision,
    ]
    if threads:
        cmd += ["--threads", str(threads)]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def diff(a: list, b: list) -> tuple[float, int]:
    d = [np.abs(x.astype(np.int16) - y.astype(np.int16)) for x, y in zip(a, b, strict=True)]
    return float(np.mean([x.mean() for x in d])), int(max(x.max() for x in d))


def main() -> None:
    args = parse_args()
    h, w = (int(v) for v in args.size.lower().split("x"))
    threads = args.threads or available_cores()
    torch.set_num_threads(threads)
    feats = cpu_features()
    fast_bf16 = feats.fast_bf16
    print(
        f"torch {torch.__version__}, {threads} threads, CPU capability "
        f"{torch.backends.cpu.get_cpu_capability()}, best flag {feats.isa}, "
        f"AMX/AVX512-BF16: {fast_bf16}; load average {os.getloadavg()[0]:.1f}"
    )
    print('"naive" = the PhotoSketch loop built from our own generator and resampler')
    from sketchify.translate.backends import native

    k = native.kernels(8)
    kind = "torch"
    if k:
        gemms = f"our GEMMs (panels of {k.panel})" if k.panel else "torch's bmm GEMMs"
        kind = f"native, {k.width}-lane vectors, {gemms} ({k.path.name})"
    print(f"fast kernels: {kind} (SKETCHIFY_NATIVE={os.environ.get(native.ENV_SWITCH, 'unset')})")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        ckpt_path = make_checkpoint(args, work)
        ckpt = load_translator(ckpt_path)
        g = ckpt.generator
        refused = supports(g, k)
        print(
            "fast path: "
            + (f"the torch steps ({refused})" if refused else "the native engine, every layer; "
               "`sketchify translate` runs it without importing torch")
        )  # fmt: skip
        files = []
        for i, img in enumerate(scenes(args.images, h, w)):
            files.append(work / "in" / f"img{i:03d}.jpg")
            files[-1].parent.mkdir(exist_ok=True)
            cv2.imwrite(
                str(files[-1]), cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95]
            )
        decoded = [cv2.cvtColor(cv2.imread(str(f)), cv2.COLOR_BGR2RGB) for f in files]
        n = len(files)
        print(f"{n} images {h}x{w} -> {g.arch} ngf {g.ngf} at {ckpt.preprocess.load_size}^2")

        gflop = flops_per_image(ckpt) / 1e9
        tf32 = matmul_tflops(torch.float32, args.matmul_size)
        tbf16 = matmul_tflops(torch.bfloat16, args.matmul_size)
        print(f"model: {gflop:.1f} GFLOP/image (flop_counter, direct convolution)")
        print(f"matmul {args.matmul_size}^2: fp32 {tf32:.3f} TFLOP/s, bf16 {tbf16:.4f} TFLOP/s")
        tf32_one = None
        if args.single_thread:
            torch.set_num_threads(1)
            tf32_one = matmul_tflops(torch.float32, args.matmul_size)
            torch.set_num_threads(threads)
            print(f"matmul {args.matmul_size}^2 on 1 thread: fp32 {tf32_one:.3f} TFLOP/s")

        # naive brackets everything else: before and after, averaged
        t_before, naive_out = naive_loop(ckpt, decoded, threads)
        rows = []
        outs = {}
        for precision in args.precisions.split(","):
            count = n if precision != "bf16" or fast_bf16 else min(n, args.bf16_images)
            for per_image in (True, False) if args.batched else (True,):
                t, o = ours(ckpt, decoded[:count], precision, args.batch_size, threads, per_image)
                label = f"ours {precision}, " + (
                    "per-image forward" if per_image else "batched forward"
                )
                if count < n:
                    label += f" ({count} img)"
                rows.append((label, count / t, precision))
                outs.setdefault(precision, o)
        t_proc = None
        if not args.skip_process:
            t_proc = whole_process(
                ckpt_path, files, work / "proc", args.process_precision, args.threads
            )
        t_after, _ = naive_loop(ckpt, decoded, threads)
        t_naive = (t_before + t_after) / 2
        rows.insert(0, (f"naive (PhotoSketch loop, fp32, batch 1, {threads} thr)", n / t_naive, "fp32"))
        if args.single_thread:  # one core each: the per-core ratio, robust to other load
            count = min(n, args.single_thread)
            t1n, _ = naive_loop(ckpt, decoded[:count], 1)
            t1o, _ = ours(ckpt, decoded[:count], "fast", args.batch_size, 1, True)
            rows.append((f"naive, 1 thread ({count} img)", count / t1n, "fp32/1"))
            rows.append((f"ours fast, 1 thread ({count} img), {t1n / t1o:.2f}x naive 1 thr",
                         count / t1o, "fp32/1"))  # fmt: skip
        torch.set_num_threads(threads)

        # model FLOPs (direct convolution) over time: for `fast`, whose Winograd convs do fewer
        # multiplies, an effective rate that can exceed what its GEMMs run at
        print(f"naive: {t_before:.2f} s before ours, {t_after:.2f} s after")
        print(f"\n{'':52s} {'img/s':>7s} {'vs naive':>9s} {'TFLOP/s':>8s} {'of matmul':>9s}")
        naive_rate = n / t_naive
        for label, rate, precision in rows:
            tflops = rate * gflop / 1e3
            peak = {"bf16": tbf16, "fp32/1": tf32_one}.get(precision, tf32)
            print(
                f"{label:52s} {rate:7.2f} {rate / naive_rate:8.2f}x {tflops:8.4f} "
                f"{100 * tflops / peak:8.1f}%"
            )

        if t_proc is not None:
            ran = args.process_precision
            if ran == "auto":
                ran = ("bf16" if fast_bf16 else "fast") + " via auto"
            print(
                f"\n`sketchify translate` whole process ({ran}), {n} images: "
                f"{t_proc:.2f} s = {n / t_proc:.2f} img/s, {t_naive / t_proc:.2f}x the naive "
                f"loop ({t_naive:.2f} s in process, decoded images, no file I/O); effective "
                f"{n / t_proc * gflop / 1e3:.4f} TFLOP/s = "
                f"{100 * n / t_proc * gflop / 1e3 / tf32:.1f}% of the fp32 matmul rate"
            )
            proc_out = [
                cv2.imread(str(work / "proc" / (f.stem + ".png")), cv2.IMREAD_UNCHANGED)
                for f in files
            ]
            m, mx = diff(proc_out, naive_out)
            print(f"process outputs vs naive: mean {m:.4f}, max {mx} gray levels")

        print()
        for precision, o in outs.items():
            m, mx = diff(o, naive_out[: len(o)])
            print(f"ours {precision} vs naive: mean {m:.4f}, max {mx} gray levels ({len(o)} img)")
        if "bf16" in outs and "fp32" in outs:
            m, mx = diff(outs["bf16"], outs["fp32"][: len(outs["bf16"])])
            print(f"ours bf16 vs ours fp32: mean {m:.3f}, max {mx} gray levels")
        if not fast_bf16:
            print(
                "note: this CPU has no AMX/AVX512-BF16; bf16 runs emulated here and auto picks "
                "fast; bf16 on AMX and CUDA was not measured"
            )


if __name__ == "__main__":
    main()
