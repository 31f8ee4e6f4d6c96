"""Decoding + relabelling a LeRobot dataset vs PyAV decoding the same videos alone.

    nice -n 10 python benchmarks/lerobot_bench.py [--episodes 12] [--frames 150] [--size 256]
        [--vcodec h264] [--repeat 5]

Writes a v3.0 dataset (episodes back to back in one MP4 per camera, as LeRobot does) under a
temporary folder, then times, in the same run, after one untimed warm-up round:

* ``av alone``: PyAV opening each video and decoding every frame, with PyAV's default threading
  and with ``thread_type = "AUTO"`` (as the reader decodes), without and with the conversion to
  an RGB array every consumer of the pixels needs. The faster setting of each is the baseline;
* ``reader``: ``sketchify.episodes.read_recording`` (parquet rows, seek, decode, match by
  timestamp, JPEG once);
* ``relabel``: ``sketchify relabel DATASET OUT --goal-mix image=1 --workers 1`` in-process (raw
  goals: no translator) and, with ``--translator-mix``, the default goal mix (T runs on one goal
  frame per episode).

Rounds interleave the methods and each one's best round counts. Rates are frames per second;
the rate ratios are what the issue's target (>= 0.70 of PyAV alone) is about. CPU ms per frame
counts every thread of the process, so a ratio of those says how much more work a method does,
whatever the load; the wall rates move with what else the machine runs (the load average is
printed before and after).

    python benchmarks/lerobot_bench.py --round-trip examples/bags

measures the relabel -> export -> read -> relabel round trip per codec instead (PSNR per frame).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from sketchify.hardware import cpu_model

CAMERA = "observation.images.top"
ENCODERS = {"h264": "libx264", "mpeg4": "mpeg4", "av1": "libsvtav1"}


def _picture(ep: int, t: int, size: int) -> np.ndarray:
    """A textured moving scene: decoding cost like a camera's, not like a flat colour."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    img = np.empty((size, size, 3), np.float32)
    img[..., 0] = 128 + 100 * np.sin((xx + 3 * t) / 9.0 + ep)
    img[..., 1] = 128 + 100 * np.cos((yy - 2 * t) / 7.0)
    img[..., 2] = (xx * yy / size + 5 * t) % 255
    return img.astype(np.uint8)


def write_dataset(root: Path, episodes: int, frames: int, size: int, vcodec: str, fps: int = 30) -> None:
    vpath = root / f"videos/{CAMERA}/chunk-000/file-000.mp4"
    vpath.parent.mkdir(parents=True)
    rows, meta = [], []
    with av.open(str(vpath), "w", format="mp4") as c:
        s = c.add_stream(ENCODERS[vcodec], rate=fps)
        s.width = s.height = size
        s.pix_fmt = "yuv420p"
        pts = 0
        for ep in range(episodes):
            meta.append({"episode_index": ep, "tasks": [f"task {ep % 3}"], "length": frames,
                         "data/chunk_index": 0, "data/file_index": 0,
                         "dataset_from_index": pts, "dataset_to_index": pts + frames,
                         f"videos/{CAMERA}/chunk_index": 0, f"videos/{CAMERA}/file_index": 0,
                         f"videos/{CAMERA}/from_timestamp": pts / fps,
                         f"videos/{CAMERA}/to_timestamp": (pts + frames) / fps})  # fmt: skip
            for t in range(frames):
                f = av.VideoFrame.from_ndarray(_picture(ep, t, size), format="rgb24")
                f.pts = pts
                for p in s.encode(f):
                    c.mux(p)
                rows.append((ep, t, pts))
                pts += 1
        for p in s.encode():
            c.mux(p)
    n = len(rows)
    ep_i = np.array([r[0] for r in rows], np.int64)
    t_i = np.array([r[1] for r in rows], np.int64)
    actions = np.random.default_rng(0).normal(size=(n, 7)).astype(np.float32)
    table = pa.table({
        "action": pa.FixedSizeListArray.from_arrays(pa.array(actions.reshape(-1)), 7),
        "timestamp": pa.array((t_i / fps).astype(np.float32)),
        "frame_index": pa.array(t_i), "episode_index": pa.array(ep_i),
        "index": pa.array(np.arange(n, dtype=np.int64)), "task_index": pa.array(ep_i % 3),
    })  # fmt: skip
    (root / "data/chunk-000").mkdir(parents=True)
    pq.write_table(table, root / "data/chunk-000/file-000.parquet")
    (root / "meta/episodes/chunk-000").mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist(meta), root / "meta/episodes/chunk-000/file-000.parquet")
    pq.write_table(pa.table({"task_index": [0, 1, 2], "task": ["task 0", "task 1", "task 2"]}), root / "meta/tasks.parquet")
    info = {
        "codebase_version": "v3.0", "fps": fps, "chunks_size": 1000,
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": {
            CAMERA: {"dtype": "video", "shape": [size, size, 3], "names": ["height", "width", "channels"]},
            "action": {"dtype": "float32", "shape": [7], "names": None},
            "timestamp": {"dtype": "float32", "shape": [1]},
            **{k: {"dtype": "int64", "shape": [1]} for k in ("frame_index", "episode_index", "index", "task_index")},
        },
    }  # fmt: skip
    (root / "meta/info.json").write_text(json.dumps(info))


Timing = tuple[int, float, float]  # frames, wall seconds, CPU seconds (all threads)


def _timed(fn: Callable[[], int]) -> Timing:
    wall, cpu = time.perf_counter(), time.process_time()
    n = fn()
    return n, time.perf_counter() - wall, time.process_time() - cpu


def av_alone(root: Path, to_array: bool, thread_type: str | None) -> Timing:
    return _timed(lambda: _decode_all(root, to_array, thread_type))


def _decode_all(root: Path, to_array: bool, thread_type: str | None) -> int:
    n = 0
    for path in sorted((root / "videos").rglob("*.mp4")):
        with av.open(str(path)) as c:
            stream = c.streams.video[0]
            if thread_type is not None:
                stream.thread_type = thread_type
            for frame in c.decode(stream):
                if to_array:
                    frame.to_ndarray(format="rgb24")
                n += 1
    return n


def reader(root: Path) -> Timing:
    from sketchify.episodes import read_recording

    return _timed(lambda: sum(len(e) for e in read_recording(root)))


def _relabel_cli(inputs: Path, out: Path, *extra: str) -> int:
    """``sketchify relabel INPUTS OUT --workers 1 ...`` in-process; its exit code."""
    from sketchify.cli import main

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return main(["relabel", str(inputs), str(out), "--workers", "1", "--no-progress", *extra])


def relabel(root: Path, out: Path, mix: str | None) -> Timing:
    def run() -> int:
        code = _relabel_cli(root, out, *(("--goal-mix", mix) if mix else ()))
        if code != 0:
            raise SystemExit(f"sketchify relabel {root} exited {code}")
        return int(json.loads((out / "manifest.json").read_text())["totals"]["steps"])

    return _timed(run)


def round_trip(recordings: Path, tmp: Path, vcodecs: list[str]) -> None:
    """relabel -> export -> read back -> relabel again: equal keys, actions, state, stamps and
    instructions, and the PSNR of every frame of the second relabel against the first."""
    from sketchify.export import ExportConfig, export_lerobot
    from sketchify.shards import open_shards

    first = tmp / "rt-first"
    assert _relabel_cli(recordings, first) == 0
    before = {s.key: s for s in open_shards(first)}
    for vcodec in vcodecs:
        dest, again = tmp / f"rt-{vcodec}", tmp / f"rt-{vcodec}-again"
        export_lerobot(ExportConfig(str(first), str(dest), vcodec=vcodec, progress=False))
        size = sum(p.stat().st_size for p in (dest / "videos").rglob("*.mp4"))
        assert _relabel_cli(dest, again) == 0
        after = {s.key: s for s in open_shards(again)}
        same = sorted(after) == sorted(before) and all(
            np.array_equal(a.actions, after[k].actions) and np.array_equal(a.timestamps, after[k].timestamps)
            and a.meta["instruction"] == after[k].meta["instruction"]
            and (a.state is None or np.array_equal(a.state, after[k].state))
            for k, a in before.items()
        )  # fmt: skip
        psnr = [_psnr(a.frame_rgb(i), after[k].frame_rgb(i)) for k, a in before.items() for i in range(len(a))]
        print(f"round trip {vcodec:5s}: {len(before)} episodes, {len(psnr)} frames, actions/stamps/instructions/state "
              f"{'equal' if same else 'DIFFER'}; PSNR worst {min(psnr):.1f} dB, mean {np.mean(psnr):.1f} dB; "
              f"videos {size / 1024:.0f} KiB")  # fmt: skip


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return 99.0 if mse == 0 else 10 * np.log10(255.0**2 / mse)


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _methods(root: Path, tmp: Path, translator_mix: bool) -> dict[str, Callable[[], Timing]]:
    outs = iter(range(1_000_000))

    def job(mix: str | None) -> Callable[[], Timing]:
        return lambda: relabel(root, tmp / f"out{next(outs)}", mix)

    runs: dict[str, Callable[[], Timing]] = {}
    for thread_type in (None, "AUTO"):
        label = "default threads" if thread_type is None else f"thread_type {thread_type}"
        runs[f"av alone, decode only, {label}"] = lambda t=thread_type: av_alone(root, False, t)
        runs[f"av alone, decode + RGB, {label}"] = lambda t=thread_type: av_alone(root, True, t)
    runs["reader (decode, match, JPEG)"] = lambda: reader(root)
    runs["relabel, raw goals (image=1)"] = job("image=1")
    if translator_mix:
        runs["relabel, default goal mix (T)"] = job(None)
    return runs


def _report(best: dict[str, Timing]) -> None:
    for name, (n, wall, cpu) in best.items():
        print(f"{name:40s} {n:6d} frames {wall:7.3f} s {n / wall:8.1f} frames/s  {1e3 * cpu / n:6.3f} ms CPU/frame")
    ours = [k for k in best if not k.startswith("av alone")]
    for kind in ("decode only", "decode + RGB"):
        base = max((k for k in best if k.startswith(f"av alone, {kind}")), key=lambda k: best[k][0] / best[k][1])
        bn, bw, bc = best[base]
        for name in ours:
            n, w, c = best[name]
            print(f"{name} / {base}: rate {(n / w) / (bn / bw):.2f}, CPU {(bc / bn) / (c / n):.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=12)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--vcodec", choices=sorted(ENCODERS), default="h264")
    ap.add_argument("--repeat", type=int, default=5, help="best of N for each measurement")
    ap.add_argument("--translator-mix", action="store_true", help="also relabel with the default goal mix (T)")
    ap.add_argument(
        "--round-trip", metavar="RECORDINGS", type=Path, default=None,
        help="instead: the relabel -> export -> relabel round trip of RECORDINGS (e.g. examples/bags), per codec",
    )  # fmt: skip
    args = ap.parse_args()
    if args.round_trip is not None:
        print(f"CPU: {cpu_model()}; PyAV {av.__version__}")
        with tempfile.TemporaryDirectory() as tmp:
            round_trip(args.round_trip, Path(tmp), ["h264", "av1", "mpeg4"])
        return
    print(f"CPU: {cpu_model()} ({os.cpu_count()} cores); PyAV {av.__version__}; {args.episodes} episodes x "
          f"{args.frames} frames, {args.size}x{args.size} {args.vcodec}; load average {_load()}")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "bench"
        write_dataset(root, args.episodes, args.frames, args.size, args.vcodec)
        runs = _methods(root, Path(tmp), args.translator_mix)
        for fn in runs.values():  # warm-up: imports, file cache, first-call costs
            fn()
        best: dict[str, Timing] = {}
        for _ in range(args.repeat):
            for name, fn in runs.items():
                r = fn()
                if name not in best or r[1] < best[name][1]:
                    best[name] = r
        _report(best)
    print(f"load average after: {_load()}")


if __name__ == "__main__":
    main()
