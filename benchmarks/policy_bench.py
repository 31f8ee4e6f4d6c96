"""Policy figures on this machine: parameters, training samples/s, inference latency, data loading.

    python benchmarks/policy_bench.py                    # tiny and small, quick
    python benchmarks/policy_bench.py --presets tiny,small,rt1 --device cuda --steps 20

Per preset: parameter count; training samples/s (random batches, fp32 and bf16 autocast, the
full step: forward, loss, backward, AdamW), beside fp32 with the convolutions in NCHW layout (the
baseline for the channels-last default); inference latency per action of ``Policy.act`` (the
cached-token path) against the baseline of running the full D-frame window through the network
each step; and the data loader's windows/s on synthetic shards at the preset's image size (0 and
N workers), against the samples/s training consumes.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from sketchify.policy import Policy, PolicyNetwork, count_parameters, resolve_config
from sketchify.policy.action_tokenizer import ActionTokenizer
from sketchify.policy.data import ShardWindows, WindowConfig, action_statistics, collate
from sketchify.policy.train import token_loss
from sketchify.shards import ShardSample, shard_name, write_shard

ACTION_DIM = 11
BATCH = {"tiny": 16, "sim": 16, "small": 8, "rt1": 2}


IMAGE_SIZE = 0  # --image-size: 0 keeps each preset's


def _config(preset: str):
    return resolve_config(preset, action_dim=ACTION_DIM, **({"image_size": IMAGE_SIZE} if IMAGE_SIZE else {}))


def _timed(fn, repeats: int, warmup: int = 1) -> float:
    """Seconds per call of ``fn`` (median of ``repeats``, after ``warmup`` calls)."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def train_samples_per_s(preset: str, device: str, precision: str, steps: int,
                        layout: torch.memory_format = torch.channels_last) -> float:
    cfg = _config(preset)
    net = PolicyNetwork(cfg)
    net.use_memory_format(layout)
    net = net.to(device).train()
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
    b, s = BATCH[preset], cfg.image_size
    frames = torch.randint(0, 256, (b, cfg.history, s, s, 3), dtype=torch.uint8, device=device)
    goal = torch.randint(0, 256, (b, s, s, 3), dtype=torch.uint8, device=device)
    tokens = torch.randint(0, 256, (b, cfg.history, cfg.chunk * ACTION_DIM), device=device)
    valid = torch.ones(b, cfg.history, dtype=torch.bool, device=device)

    def step():
        with torch.autocast(torch.device(device).type, torch.bfloat16, enabled=precision == "bf16"):
            logits = net(frames, goal)
        loss, _, _ = token_loss(logits, tokens, valid)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if device == "cuda":
            torch.cuda.synchronize()

    return b / _timed(step, steps)


def inference_ms(preset: str, device: str, actions: int) -> tuple[float, float]:
    """(ms per Policy.act with cached tokens, ms per full-window forward: the baseline)."""
    cfg = _config(preset)
    tok = ActionTokenizer.fit(np.stack([np.zeros(ACTION_DIM), np.ones(ACTION_DIM)]))
    policy = Policy(PolicyNetwork(cfg), tok, device)
    rng = np.random.default_rng(0)
    obs = rng.integers(0, 256, (cfg.image_size, cfg.image_size, 3), dtype=np.uint8)
    policy.reset(obs)

    def act():
        policy.act(obs)
        if device == "cuda":
            torch.cuda.synchronize()

    window = torch.from_numpy(obs).to(device)[None, None].expand(1, cfg.history, -1, -1, -1)
    goal = torch.from_numpy(obs).to(device)[None]

    @torch.inference_mode()
    def full():
        policy.network(window, goal)[0, -1].argmax(-1).cpu()

    return _timed(act, actions, 2) * 1e3, _timed(full, actions, 2) * 1e3


def _synthetic_shards(out: Path, size: int, episodes: int = 8, frames: int = 20) -> Path:
    rng = np.random.default_rng(0)
    samples = []
    for e in range(episodes):
        images = []
        for _ in range(frames):  # textured frames, so JPEG decoding costs what a camera's would
            img = cv2.GaussianBlur(rng.integers(0, 256, (size, size, 3), dtype=np.uint8), (9, 9), 3)
            images.append(cv2.imencode(".jpg", img)[1].tobytes())
        png = cv2.imencode(".png", np.full((size, size, 3), 255, np.uint8))[1].tobytes()
        samples.append(ShardSample(
            key=f"ep{e:03d}", meta={"action_names": [f"a{i}" for i in range(ACTION_DIM)]}, goal=images[-1],
            sketch=png, actions=rng.normal(size=(frames, ACTION_DIM)).astype(np.float32),
            timestamps=np.arange(frames, dtype=np.int64), obs=tuple(("jpg", im) for im in images)))
    for i in range(0, episodes, 2):
        write_shard(out / shard_name(i // 2), samples[i:i + 2])
    return out


def loader_windows_per_s(preset: str, shards: list[Path], workers: int, windows: int) -> float:
    cfg = _config(preset)
    actions, names = action_statistics(shards)
    tok = ActionTokenizer.fit(actions, names)
    wcfg = WindowConfig("sketch", cfg.image_size, cfg.history, cfg.crop_scale, shuffle_buffer=64)
    loader = torch.utils.data.DataLoader(ShardWindows(shards, tok, wcfg), batch_size=8,
                                         collate_fn=collate, num_workers=workers)
    it = iter(loader)
    next(it)  # workers started, shuffle buffer filled
    t = time.perf_counter()
    for _ in range(windows // 8):
        next(it)
    return (windows // 8) * 8 / (time.perf_counter() - t)


RECIPE = {"history": 1, "image_size": 80, "view": (0.28, 0.33, 0.62), "keypoints": 16, "crop_scale": 1.0,
          "state_mean": (0.0,) * 9, "state_std": (1.0,) * 9}  # examples/recipe_move_near.sh's sim preset


def recipe_step_shares(steps: int, batch: int = 16, compile_too: bool = False) -> None:
    """The recipe's training step (one rank: batch 16, one thread, fp32, real data loader over
    synthetic 128 px shards with the decoded-frame cache), timed part by part, and side by side
    with variants of the same model and data, each with its loss after the same steps (a speed-up
    must not change what is learned): the baseline is the step as it was before fused AdamW
    (foreach AdamW); fused AdamW is what train-policy runs now; --ema and torch.compile beside."""
    from sketchify.policy.train import WeightAverage

    cfg = resolve_config("sim", action_dim=ACTION_DIM, **RECIPE)
    with tempfile.TemporaryDirectory() as tmp:
        shards = sorted(_synthetic_shards(Path(tmp), 128, episodes=16, frames=40).glob("shard-*.tar"))
        actions, names = action_statistics(shards)
        tok = ActionTokenizer.fit(actions, names)
        wcfg = WindowConfig("sketch", cfg.image_size, cfg.history, cfg.crop_scale, view=cfg.view,
                            random_crop=False, shuffle_buffer=256, cache_mb=1024, chunk=cfg.chunk)
        windows = iter(ShardWindows(shards, tok, wcfg))
        batches = [collate(b) for b in _take(windows, batch, 16 * 40 // batch)]  # an epoch: the cache warm
        batches = batches[: steps + 3] + [collate(b) for b in _take(windows, batch, steps + 3 - len(batches))]
        # The loader's share, timed on its own: in training it runs in the same process, in turn.
        data_s = _timed(lambda: collate([next(windows) for _ in range(batch)]), 10)

        def run(variant: str) -> tuple[dict[str, float], float]:
            torch.manual_seed(0)
            net = PolicyNetwork(cfg).train()
            opt = torch.optim.AdamW(net.parameters(), lr=1e-3, fused=variant != "foreach AdamW")
            model = torch.compile(net) if variant == "torch.compile" else net
            average = WeightAverage(net, 0.999) if variant == "fused + --ema" else None
            parts = dict.fromkeys(("encoder", "transformer", "loss", "backward", "optimizer"), 0.0)
            for i, b in enumerate(batches):
                state = torch.zeros(batch, cfg.history, 9)
                t0 = time.perf_counter()
                if variant == "torch.compile":
                    logits = model(b["frames"], b["goal"], None, state)
                    t1 = t2 = time.perf_counter()
                else:
                    tokens = net.encode(b["frames"], b["goal"], None, state)
                    t1 = time.perf_counter()
                    logits = net.decode(tokens)
                    t2 = time.perf_counter()
                loss, _, _ = token_loss(logits, b["tokens"], b["valid"], b["future"])
                t3 = time.perf_counter()
                opt.zero_grad()
                loss.backward()
                t4 = time.perf_counter()
                torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
                opt.step()
                if average is not None:
                    average.update(net, i)
                t5 = time.perf_counter()
                if i >= 3:  # after warm-up (and compilation)
                    for k, dt in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4), strict=True):
                        parts[k] += dt / steps
            return parts, float(loss.detach())

        print(f"\n[recipe] sim preset, {cfg.image_size}px, history 1, keypoints 16, state; batch {batch}, "
              f"{torch.get_num_threads()} thread(s), fp32; {steps} timed steps")
        base = None
        for variant in ("foreach AdamW", "fused AdamW", "fused + --ema") + (("torch.compile",) if compile_too else ()):
            t = time.perf_counter()
            parts, loss = run(variant)
            step_s = sum(parts.values()) + data_s
            base = base or step_s
            shares = ", ".join(f"{k} {v / step_s:.0%}" for k, v in parts.items() if v > 0)
            print(f"  {variant:14s} {batch / step_s:6.1f} samples/s ({base / step_s:.2f}x foreach AdamW), "
                  f"loss after {len(batches)} steps {loss:.4f}; data {data_s / step_s:.0%}, {shares}; "
                  f"run {time.perf_counter() - t:.0f} s")


def _take(it, batch: int, n: int):
    for _ in range(n):
        yield [next(it) for _ in range(batch)]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--presets", default="tiny,small", help="comma-separated presets (tiny,sim,small,rt1)")
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="where to run")
    p.add_argument("--precisions", default="fp32,bf16", help="training precisions to time")
    p.add_argument("--steps", type=int, default=3, help="timed training steps per measurement")
    p.add_argument("--actions", type=int, default=10, help="timed act() calls")
    p.add_argument("--workers", type=int, default=2, help="DataLoader workers for the loader figure")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    p.add_argument("--image-size", type=int, default=0, help="input size for every preset (0: the preset's)")
    p.add_argument("--recipe", action="store_true",
                   help="only the recipe's training step: its parts' shares and the variants beside it")
    p.add_argument("--compile", action="store_true",
                   help="with --recipe: also torch.compile (its compilation takes minutes on 2 cores)")
    args = p.parse_args()
    global IMAGE_SIZE
    IMAGE_SIZE = args.image_size
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, device {args.device}, {torch.get_num_threads()} threads")
    if args.recipe:
        recipe_step_shares(max(args.steps, 20), compile_too=args.compile)
        return
    for preset in args.presets.split(","):
        cfg = _config(preset)
        with torch.device("meta"):
            n = count_parameters(PolicyNetwork(cfg))
        print(f"\n[{preset}] {cfg.image_size}px, parameters {n:,} (A = {ACTION_DIM})")
        train_rate = {}
        for precision in args.precisions.split(","):
            train_rate[precision] = train_samples_per_s(preset, args.device, precision, args.steps)
            print(f"  training {precision}: {train_rate[precision]:.1f} samples/s (batch {BATCH[preset]})")
        nchw = train_samples_per_s(preset, args.device, "fp32", args.steps, torch.contiguous_format)
        print(f"  baseline layout NCHW, fp32: {nchw:.1f} samples/s "
              f"(channels-last is {train_rate.get('fp32', nchw) / nchw:.2f}x)")
        cached, full = inference_ms(preset, args.device, args.actions)
        print(f"  inference: {cached:.1f} ms/action with cached frame tokens; "
              f"baseline full window {full:.1f} ms ({full / cached:.1f}x)")
        with tempfile.TemporaryDirectory() as tmp:
            shards = sorted(_synthetic_shards(Path(tmp), cfg.image_size).glob("shard-*.tar"))
            need = max(train_rate.values())
            for workers in sorted({0, args.workers}):
                rate = loader_windows_per_s(preset, shards, workers, 64)
                print(f"  data loader, {workers} workers: {rate:.0f} windows/s "
                      f"({rate / need:.1f}x what training at {need:.1f} samples/s consumes)")


if __name__ == "__main__":
    main()
