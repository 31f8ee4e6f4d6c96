"""The trunk's Winograd GEMMs: the native kernels' ``gemm_points`` against torch's ``bmm`` (MKL).

One residual conv of PhotoSketch's trunk at 256x256 is 100 Winograd points, each a (tiles, C) @
(C, C) GEMM: 64 x 256 @ 256 x 256, the (tiles, C) matrices read with a row stride from the
tile-major buffer the transform kernels write, as ``FusedResnetTrunk`` runs them. Both sides get
the same inputs on one thread and take turns (``--repeat`` rounds, best of each), with the
filters fresh from memory (``--convs`` distinct convs cycled, as nine blocks stream theirs) and,
for comparison, one conv's filters over and over (they stay in cache). Prints GFLOP/s and the
ratio; both give the same bits on the machines seen so far (checked, printed).

    python benchmarks/gemm_bench.py
    python benchmarks/gemm_bench.py --channels 64 --tiles 64     # a resnet_6blocks:16 student
"""

from __future__ import annotations

import argparse
import time

import torch

from sketchify.hardware import cpu_features, cpu_model
from sketchify.translate.backends import native
from sketchify.translate.backends.winograd import DEFAULT_TILE, transformed_filters


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--channels", type=int, default=256, help="C (default 256: ngf 64's trunk)")
    p.add_argument("--tiles", type=int, default=64, help="tiles per image (default 64: 256 px)")
    p.add_argument("--convs", type=int, default=6, help="distinct convs cycled (default 6)")
    p.add_argument("--repeat", type=int, default=5, help="rounds, best of them (default 5)")
    return p.parse_args()


def main() -> None:
    args = parse_args()
    torch.set_num_threads(1)
    k = native.kernels(DEFAULT_TILE)
    if k is None:
        raise SystemExit("no native kernels here (no C compiler, or SKETCHIFY_NATIVE=0)")
    panel = 2 * k.width  # ours, whether or not the trunk takes them on this CPU (k.panel)
    c, t, points = args.channels, args.tiles, k.n * k.n
    if c % panel:
        raise SystemExit(f"--channels must be a multiple of {panel} (our GEMMs' panels)")
    feats = cpu_features()
    print(f"{cpu_model()}, best flag {feats.isa}; {k.width}-lane kernels, panels of {panel}; "
          f"the trunk uses {'ours' if k.panel else 'bmm'} here; torch {torch.__version__}, 1 thread")  # fmt: skip
    gen = torch.Generator().manual_seed(0)
    v = torch.randn(t, points, c, generator=gen)  # tile-major, as wino_in writes it
    weights = [torch.randn(c, c, 3, 3, generator=gen) / (3 * c**0.5) for _ in range(args.convs)]
    # the trunk's two layouts of the same transformed filters: bmm's and our panels
    plain = [transformed_filters(w, DEFAULT_TILE) for w in weights]
    packed = [transformed_filters(w, DEFAULT_TILE, panel) for w in weights]
    ours, theirs = torch.empty(t, points, c), torch.empty(t, points, c)

    def run_ours(i: int) -> None:
        k.gemm_points(a=v, sa=c, lda=points * c, b=packed[i], sb=c * c, c=ours, sc=c,
                      ldc=points * c, points=points, rows=t, cols=c, depth=c)  # fmt: skip

    def run_bmm(i: int) -> None:
        torch.bmm(v.permute(1, 0, 2), plain[i], out=theirs.permute(1, 0, 2))

    flops = 2 * points * t * c * c
    for label, cycle in (("filters from memory", args.convs), ("filters in cache", 1)):
        best = {"ours": float("inf"), "bmm": float("inf")}
        for _ in range(args.repeat):
            for name, fn in (("ours", run_ours), ("bmm", run_bmm)):
                fn(0)  # warm
                start = time.perf_counter()
                for i in range(2 * cycle):
                    fn(i % cycle)
                best[name] = min(best[name], (time.perf_counter() - start) / (2 * cycle))
        rate = {name: flops / s / 1e9 for name, s in best.items()}
        print(f"{label:20s}: ours {rate['ours']:6.1f} GFLOP/s, bmm {rate['bmm']:6.1f} GFLOP/s, "
              f"ours/bmm {best['bmm'] / best['ours']:.2f}x")  # fmt: skip
    run_ours(0)
    run_bmm(0)
    print(f"same bits as bmm: {torch.equal(ours, theirs)}; "
          f"max difference {(ours - theirs).abs().max().item():.2e}")


if __name__ == "__main__":
    main()
