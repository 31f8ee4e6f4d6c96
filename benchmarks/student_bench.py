"""Distilled students against the teacher: ms per image of T's forward, and the speed-up.

The teacher is PhotoSketch's shape (resnet_9blocks ngf 64, batch norm run per image); students
are what ``sketchify distill --student`` builds (resnet_6blocks at ngf N, instance norm). All get
random weights (torch's default init) and run through the same ``Translator.forward_uint8``
relabel uses, on the same random images at the load size, one process, all cores, each image on
its own core (the CPU default). Rows take turns (``--repeat`` rounds, best of each), so a change
of load on a shared machine touches every column alike.

    python benchmarks/student_bench.py                              # 256 and 128 px, fast and bf16
    python benchmarks/student_bench.py --sizes 256 --precisions fast --images 8   # quicker
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from sketchify.hardware import cpu_features, cpu_model
from sketchify.translate.checkpoints import PreprocessConfig, TranslatorCheckpoint
from sketchify.translate.generators import GeneratorConfig, build_generator
from sketchify.translate.translator import Translator, available_cores

TEACHER = "resnet_9blocks:64"


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--students", default="resnet_6blocks:32,resnet_6blocks:24,resnet_6blocks:16")
    p.add_argument("--sizes", default="256,128", help="load sizes (default 256,128)")
    p.add_argument("--precisions", default="fast,bf16", help="(default fast,bf16)")
    p.add_argument("--images", type=int, default=16, help="images per timing (default 16)")
    p.add_argument("--repeat", type=int, default=2, help="rounds, best of them (default 2)")
    return p.parse_args()


def checkpoint(spec: str, size: int) -> TranslatorCheckpoint:
    arch, ngf = spec.split(":")
    norm = "batch" if spec == TEACHER else "instance"
    cfg = GeneratorConfig(arch, int(ngf), norm, 3, 1)
    torch.manual_seed(0)
    net = build_generator(cfg)
    for m in net.modules():
        if isinstance(m, torch.nn.Conv2d | torch.nn.ConvTranspose2d):
            m.reset_parameters()
    state = {k: v.clone() for k, v in net.state_dict().items()}
    return TranslatorCheckpoint(f"{spec}.mem", "0" * 64, cfg, PreprocessConfig(size), {}, state)


def main() -> None:
    args = parse_args()
    feats = cpu_features()
    print(f"{cpu_model()}, {available_cores()} cores, best flag {feats.isa}, torch "
          f"{torch.__version__}, load average {os.getloadavg()[0]:.1f}")  # fmt: skip
    if not feats.fast_bf16 and "bf16" in args.precisions.split(","):
        print("note: bf16 is emulated on this CPU (no AMX/AVX512-BF16); auto picks fast here")
    specs = [TEACHER, *args.students.split(",")]
    rng = np.random.default_rng(0)
    for size in (int(s) for s in args.sizes.split(",")):
        batch = rng.integers(0, 256, (args.images, size, size, 3), dtype=np.uint8)
        for precision in args.precisions.split(","):
            tr = {s: Translator(checkpoint(s, size), precision=precision) for s in specs}
            for t in tr.values():
                t.forward_uint8(batch[:2])  # warm-up: oneDNN primitives, first touch
            best = dict.fromkeys(specs, float("inf"))
            for _ in range(args.repeat):
                for s in specs:
                    t0 = time.perf_counter()
                    tr[s].forward_uint8(batch)
                    best[s] = min(best[s], (time.perf_counter() - t0) / args.images * 1e3)
            cells = [f"{best[TEACHER]:.1f} ms"]
            cells += [f"{best[s]:.1f} ({best[TEACHER] / best[s]:.1f}x)" for s in specs[1:]]
            print(f"{size} px, {precision}: " + " | ".join(f"{s} {c}" for s, c in zip(specs, cells, strict=True)))


if __name__ == "__main__":
    main()
