"""How close is ``sketchify relabel`` to what the machine allows, and what does a worker hold?

On generated recordings (default 200 episodes x 40 frames of 256x256 JPEG, plain MCAP files made
with the same scene as examples/make_examples.py), for each engine and worker count this prints,
every column measured here:

- ``wall``: the whole job in a fresh process (interpreter, imports, plan, workers, T, shards),
  the fastest of ``--repeat`` runs (3), the worker counts taking turns; stdout and stderr are
  piped, so a child process still holding them after the job counts;
- ``startT``: the same for a one-episode input, the first recording whose goal needs T (torch
  imported, T loaded): what a run costs before it does any work, and what any job of many
  episodes pays before its workers run;
- ``start0``: the same for the first recording whose goal needs no T (torch is never imported);
- ``ep/s``, ``frames/s``: over ``wall``; ``frames/s>start``: over ``wall - startT``, the rate
  once the workers run (the fixed start-up excluded);
- ``io``: the I/O floor: every message of every recording read with the mcap library (chunks
  decompressed, CRCs checked; no CDR or image decoding) and its bytes written into tar files,
  fsynced, with the same number of processes;
- ``T``: the translator floor: the goal frames relabel sends to T (the same ones, chosen by the
  mix) decoded and pushed through T alone, in the same batches, with the same processes;
- ``bound``: 1.25 x (io + T) / workers + startT, the issue's target for ``wall``;
- ``rss/worker``: the peak RSS of the largest process that ran parts (the main process with one
  local worker).

Last, per engine, the throughput of each worker count over one worker's (the issue's ">= 1.8x"),
and whether every run (each engine, worker count and repeat) wrote the same shard bytes.

With ``--cpu`` each row is followed by the CPU time of every process of the job's fastest run
and when it started (main, forkserver, workers): a second worker that waits shows as a late
start or a short CPU time, and CPU time does not depend on the machine's other load as wall
time does.

With ``--big-mb N`` it also relabels one recording of about N MB (large noise frames) with 1 and
2 workers and prints the peak RSS per worker.

    python benchmarks/relabel_bench.py --episodes 200 --frames 40 --size 256      # the issue's run
    python benchmarks/relabel_bench.py --episodes 16 --frames 8 --workers 1,2     # a quick check
    python benchmarks/relabel_bench.py --episodes 300 --frames 60 --workers 1,2 --cpu  # who waits
    python benchmarks/relabel_bench.py --engines local,ray --big-mb 2000          # Ray, and RSS
"""

from __future__ import annotations

import argparse
import io
import json
import multiprocessing
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

from sketchify.hardware import cpu_model
from sketchify.relabel.config import usable_cores

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "examples"))


def make_recordings(directory: Path, episodes: int, frames: int, size: int) -> list[Path]:
    from make_examples import EXAMPLES, Scene, write_recording

    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(episodes):
        base = EXAMPLES[i % len(EXAMPLES)][0]
        jitter = (i // len(EXAMPLES)) * 0.013 % 0.2
        scene = Scene(
            name=f"bench_{i:05d}",
            instruction=base.instruction,
            block_bgr=base.block_bgr,
            start=(base.start[0] + jitter, base.start[1]),
            target=(base.target[0], base.target[1] - jitter),
            distractors=base.distractors,
        )
        path = directory / f"{scene.name}.mcap"
        write_recording(path, "mcap", scene, frames, size, size)
        paths.append(path)
    return paths


def make_big_recording(path: Path, megabytes: int, side: int = 1024) -> int:
    """One MCAP recording of about ``megabytes`` MB: noise JPEGs (incompressible, ~0.5 MB each,
    a few distinct ones reused) with an action per frame. Returns the frame count."""
    import cv2

    from sketchify.episodes.writer import RecordingWriter, header

    rng = np.random.default_rng(0)
    jpegs = [
        cv2.imencode(".jpg", rng.integers(0, 255, (side, side, 3), np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
        for _ in range(4)
    ]  # fmt: skip
    frames = max(2, megabytes * 1_000_000 // len(jpegs[0]))
    layout = {"dim": [{"label": f"a{i}", "size": 1, "stride": 1} for i in range(7)]}
    start, period = 1_700_000_000_000_000_000, 100_000_000
    with RecordingWriter(path, "mcap") as w:
        w.write("/instruction", "std_msgs/msg/String", start, {"data": "a long episode"})
        for t in range(frames):
            ns = start + t * period
            msg = {"header": header(ns, "camera"), "format": "jpeg", "data": jpegs[t % len(jpegs)]}
            w.write("/camera/image/compressed", "sensor_msgs/msg/CompressedImage", ns, msg)
            w.write("/action", "std_msgs/msg/Float32MultiArray", ns + 3_000_000,
                    {"layout": layout, "data": rng.standard_normal(7).astype(np.float32)})  # fmt: skip
    return frames


# -- the I/O floor -----------------------------------------------------------------------------


def _copy_messages(args: tuple[list[str], str]) -> int:
    """Read every message of the recordings and write their bytes to one tar: no decoding."""
    from mcap.reader import make_reader

    paths, tar_path = args
    n = 0
    with open(tar_path, "wb") as f, tarfile.open(fileobj=f, mode="w") as tar:
        for path in paths:
            with open(path, "rb") as rf:
                for _schema, channel, message in make_reader(rf).iter_messages():
                    info = tarfile.TarInfo(f"{Path(path).stem}.{channel.id}.{message.log_time}")
                    info.size = len(message.data)
                    tar.addfile(info, io.BytesIO(message.data))
                    n += 1
        f.flush()
        os.fsync(f.fileno())
    return n


def io_floor(paths: list[Path], workers: int, per_part: int, out: Path) -> float:
    groups = [[str(p) for p in paths[i : i + per_part]] for i in range(0, len(paths), per_part)]
    tasks = [(g, str(out / f"io-{k:06d}.tar")) for k, g in enumerate(groups)]
    out.mkdir(parents=True, exist_ok=True)
    with _ctx().Pool(workers) as pool:
        pool.map(_noop, range(workers))  # process start-up is not part of the floor
        t0 = time.perf_counter()
        pool.map(_copy_messages, tasks, chunksize=1)
        return time.perf_counter() - t0


# -- the translator floor ----------------------------------------------------------------------

_T: dict[str, object] = {}


def _t_init(translator: str | None, precision: str, batch: int, threads: int) -> None:
    import torch

    from sketchify.translate import Translator

    torch.set_num_threads(threads)
    t = Translator.load(translator, precision=precision, batch_size=batch, num_threads=threads)
    t.translate([np.zeros((64, 64, 3), np.uint8)])  # warm-up (primitive creation) is not the floor
    _T["t"] = t


def _translate(goals: list[bytes]) -> int:
    from sketchify.episodes.images import decode_compressed

    _T["t"].translate([decode_compressed(g) for g in goals])  # type: ignore[attr-defined]
    return len(goals)


def goal_frames(paths: list[Path], seed: int, mix: dict[str, float], per_part: int) -> list[list[bytes]]:
    """Per part (as relabel plans them), the last JPEG of each recording whose goal kind needs T
    (as relabel chooses it)."""
    from mcap.reader import make_reader

    from sketchify.goals.augment import choose_kind, needs_translator

    goals: list[list[bytes]] = [[] for _ in range(0, len(paths), per_part)]
    for i, path in enumerate(paths):
        if not needs_translator(choose_kind(seed, path.stem, mix)):
            continue
        last = None
        with open(path, "rb") as f:
            for _s, channel, message in make_reader(f).iter_messages():
                if channel.topic.startswith("/camera"):
                    last = message.data
        # A CDR CompressedImage ends with the JPEG bytes: find them from the SOI marker.
        assert last is not None
        goals[i // per_part].append(bytes(last[last.find(b"\xff\xd8\xff") :]))
    return goals


def translator_floor(
    goals: list[list[bytes]], workers: int, threads: int, batch: int, translator: str | None, precision: str
) -> float:
    batches = [g[j : j + batch] for g in goals for j in range(0, len(g), batch)]
    with _ctx().Pool(
        workers, initializer=_t_init, initargs=(translator, precision, batch, threads)
    ) as pool:
        pool.map(_noop, range(workers))  # model loading is not part of the floor
        t0 = time.perf_counter()
        pool.map(_translate, batches, chunksize=1)
        return time.perf_counter() - t0


def _first(paths: list[Path], seed: int, mix: dict[str, float], needs_t: bool) -> Path:
    """The first recording whose goal needs T (or needs none), as relabel draws its kind."""
    from sketchify.goals.augment import choose_kind, needs_translator

    found = (p for p in paths if needs_translator(choose_kind(seed, p.stem, mix)) == needs_t)
    return next(found, paths[0])


def _noop(_: int) -> None:
    time.sleep(0.2)


# -- relabel, in a fresh process -----------------------------------------------------------------

_RUN = """
import json, resource, sys
from sketchify.relabel import RelabelConfig, relabel
summary = relabel(RelabelConfig(**json.loads(sys.argv[1])))
own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"episodes": summary.episodes, "steps": summary.steps,
                  "workers": sorted(summary.workers), "peak_rss_kb": summary.peak_rss_kb or own}))
"""


def relabel_run(data: Path, out: Path, workers: int, engine: str, args: argparse.Namespace) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    config = {
        "inputs": [str(data)], "out": str(out), "translator": args.translator, "workers": workers,
        "threads": args.threads, "seed": args.seed, "episodes_per_shard": args.episodes_per_shard,
        "precision": args.precision, "batch_size": args.batch_size, "progress": False,
        "engine": engine,
    }  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads)}
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-c", _RUN, json.dumps(config)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, env=env, cwd=REPO,
    )  # fmt: skip
    cpu = ProcessCpu(proc.pid) if getattr(args, "cpu", False) else None
    if cpu is not None:
        while proc.poll() is None:
            cpu.poll()
            time.sleep(0.02)
    stdout, stderr = proc.communicate()
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"relabel ({engine}, {workers} workers) failed:\n{stderr}")
    result = json.loads(stdout.strip().splitlines()[-1])
    result["wall"] = wall
    result["cpu"] = cpu.summary() if cpu is not None else None
    manifest = json.loads((out / "manifest.json").read_text())
    result["shards"] = [(e["name"], e["sha256"]) for e in manifest["shards"]]  # the bytes made
    return result


class ProcessCpu:
    """The CPU time of each process of a job's tree, from /proc (``--cpu``), polled while it runs:
    where a worker waits shows as a late start or as a life much longer than its CPU time.
    Roles: ``main``, ``forkserver``, ``worker`` (the forkserver's children), ``other``."""

    def __init__(self, root: int) -> None:
        self.root = root
        self.tick = os.sysconf("SC_CLK_TCK")
        self.seen: dict[int, dict] = {}

    def poll(self) -> None:
        children: dict[int, list[int]] = {}
        stats: dict[int, list[str]] = {}
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            pid = int(stat.parent.name)
            stats[pid] = fields
            children.setdefault(int(fields[1]), []).append(pid)
        todo, tree = [self.root], []
        while todo:
            pid = todo.pop()
            tree.append(pid)
            todo += children.get(pid, [])
        for pid in tree:
            if pid not in stats:
                continue
            f = stats[pid]
            entry = self.seen.setdefault(pid, {"ppid": int(f[1]), "start": int(f[19]) / self.tick,
                                               "cmd": _cmdline(pid)})
            entry["cpu"] = (int(f[11]) + int(f[12])) / self.tick  # utime + stime
            entry["last"] = time.monotonic()

    def summary(self) -> list[dict]:
        if not self.seen:
            return []
        t0 = self.seen[self.root]["start"] if self.root in self.seen else min(e["start"] for e in self.seen.values())
        server = next((p for p, e in self.seen.items() if b"forkserver" in e["cmd"] and e["ppid"] == self.root), None)
        rows = []
        for pid, e in sorted(self.seen.items(), key=lambda kv: kv[1]["start"]):
            role = ("main" if pid == self.root else "forkserver" if pid == server
                    else "worker" if e["ppid"] == server else "other")
            rows.append({"role": role, "pid": pid, "start_s": round(e["start"] - t0, 2),
                         "cpu_s": round(e.get("cpu", 0.0), 2)})
        return rows


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def _cpu_line(engine: str, w: int, rows: list[dict]) -> str:
    parts = [f"{r['role']} {r['cpu_s']:.2f} s from +{r['start_s']:.2f} s" for r in rows]
    total = sum(r["cpu_s"] for r in rows)
    return f"#   cpu ({engine}, {w} workers): " + "; ".join(parts) + f"; total {total:.2f} s"


def _ctx():
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description="relabel throughput beside its I/O and translator floors")
    p.add_argument("--episodes", type=int, default=200, help="generated episodes (recordings)")
    p.add_argument("--frames", type=int, default=40, help="frames per episode")
    p.add_argument("--size", type=int, default=256, help="image side in pixels")
    p.add_argument("--workers", default=None, help="worker counts, e.g. 1,2,4 (default: 1..cores)")
    p.add_argument("--engines", default="local", help="engines to run: local, ray or local,ray")
    p.add_argument("--episodes-per-shard", type=int, default=16, help="episodes per shard")
    p.add_argument("--batch-size", type=int, default=8, help="goal frames per T call (and per part)")
    p.add_argument("--translator", default=None, help="checkpoint (default: the bundled one)")
    p.add_argument("--precision", default="auto", choices=("auto", "fast", "fp32", "bf16"), help="T precision")
    p.add_argument("--seed", type=int, default=0, help="relabel seed")
    p.add_argument("--threads", type=int, default=1, help="torch threads per worker (relabel --threads)")
    p.add_argument("--data", type=Path, default=None, help="keep/reuse generated recordings here")
    p.add_argument("--big-mb", type=int, default=0, help="also relabel one recording of this many MB")
    p.add_argument("--repeat", type=int, default=3,
                   help="relabel runs per row, the fastest printed (default 3: two shared cores are noisy)")
    p.add_argument("--plan", type=int, default=0, help="also time planning of this many recordings")
    p.add_argument("--cpu", action="store_true",
                   help="also print, per run, each process's CPU time and start (main, forkserver, "
                        "workers): where a second worker waits, even on a shared machine")
    return p


def _row(
    engine: str, w: int, runs: list[dict], starts: tuple[float, float], io_s: float, t_s: float
) -> str:
    best = min(runs, key=lambda r: r["wall"])
    wall, eps, steps = best["wall"], best["episodes"], best["steps"]
    start_t, start0 = starts
    bound = 1.25 * (io_s + t_s) / w + start_t
    # "n/a" when the one-episode run took longer than the whole job (the machine's load changed)
    after = f"{steps / (wall - start_t):.0f}" if wall > start_t else "n/a"
    return (
        f"{engine:6s} {w:7d} {len(best['workers']):6d}  {wall:6.2f}  {start_t:8.2f}  {start0:8.2f}  {eps / wall:6.1f}  "
        f"{steps / wall:8.0f}  {after:>14s}  {io_s:5.2f}  {t_s:5.2f}  "
        f"{bound:6.2f}  {wall / bound:10.2f}  {best['peak_rss_kb'] / 1024:10.0f}"
    )


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    counts = [int(w) for w in args.workers.split(",")] if args.workers else list(range(1, usable_cores() + 1))
    engines = [e.strip() for e in args.engines.split(",")]

    from sketchify.pipeline import Pipeline

    tmp = Path(tempfile.mkdtemp(prefix="relabel-bench-"))
    try:
        data = args.data or tmp / "data"
        paths = sorted(data.glob("*.mcap")) if data.exists() else []
        if len(paths) != args.episodes:
            t0 = time.perf_counter()
            shutil.rmtree(data, ignore_errors=True)
            paths = make_recordings(data, args.episodes, args.frames, args.size)
            print(f"generated {len(paths)} recordings in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
        one_t, one0 = tmp / "one_t", tmp / "one0"
        for need, one in ((True, one_t), (False, one0)):
            first = _first(paths, args.seed, dict(Pipeline().goal.mix), need)
            one.mkdir()
            shutil.copy(first, one / first.name)
        mb = sum(p.stat().st_size for p in paths) / 1e6
        goals = goal_frames(paths, args.seed, dict(Pipeline().goal.mix), args.batch_size)
        print(
            f"# {len(paths)} episodes x {args.frames} frames of {args.size}x{args.size} JPEG ({mb:.1f} MB), "
            f"{sum(map(len, goals))} goals need T; {cpu_model()}, {usable_cores()} cores; "
            f"{args.threads} threads/worker; precision {args.precision}; "
            f"{args.episodes_per_shard} episodes/shard, {args.batch_size} per part"
        )
        print("engine workers procs  wall_s  startT_s  start0_s  ep/s  frames/s  frames/s>start  io_s   T_s  "
              "bound_s  wall/bound  rss/worker_MB")  # fmt: skip
        walls: dict[tuple[str, int], float] = {}
        made: dict[tuple[str, int, int], list] = {}  # each run's shards (name, sha256)
        for engine in engines:
            # The timed runs of all worker counts take turns (1, 2, 1, 2, ...), so a slow spell of
            # a shared machine weighs on each count alike; each row prints its fastest.
            runs: dict[int, list[dict]] = {w: [] for w in counts}
            for _ in range(args.repeat):
                for w in counts:
                    runs[w].append(relabel_run(data, tmp / f"out{w}", w, engine, args))
            for w in counts:
                io_s = io_floor(paths, w, args.batch_size, tmp / f"io{w}")
                t_s = translator_floor(goals, w, args.threads, args.batch_size, args.translator, args.precision)
                starts = tuple(
                    min(relabel_run(d, tmp / "o1", w, engine, args)["wall"] for _ in range(args.repeat))
                    for d in (one_t, one0)
                )
                walls[engine, w] = min(r["wall"] for r in runs[w])
                made.update({(engine, w, i): r["shards"] for i, r in enumerate(runs[w])})
                print(_row(engine, w, runs[w], starts, io_s, t_s), flush=True)  # type: ignore[arg-type]
                if args.cpu:
                    print(_cpu_line(engine, w, min(runs[w], key=lambda r: r["wall"])["cpu"]), flush=True)
                shutil.rmtree(tmp / f"io{w}", ignore_errors=True)
        for (engine, w), wall in walls.items():
            if w > 1 and (engine, 1) in walls:
                print(f"# {engine}: {w} workers / 1 worker throughput = {walls[engine, 1] / wall:.2f}x")
        differ = [run for run, shards in made.items() if shards != next(iter(made.values()))]
        print(f"# shard bytes (sha256) of all {len(made)} runs: "
              + ("identical" if not differ else f"DIFFER in {differ}"))  # fmt: skip
        if args.plan:
            _planning(tmp, paths, args.plan)
        if args.big_mb:
            _big(tmp, args, counts)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


def _planning(tmp: Path, paths: list[Path], n: int) -> None:
    """The plan of ``n`` recordings (copies of the generated ones), split by file and by gap:
    from indexes only, plus the inputs' fingerprints for the manifest."""
    from sketchify.pipeline import EpisodesConfig, Pipeline
    from sketchify.relabel.job import _inputs
    from sketchify.relabel.plan import find_inputs, make_plan

    many = tmp / "many"
    many.mkdir()
    for i in range(n):
        shutil.copy(paths[i % len(paths)], many / f"rec_{i:06d}.mcap")
    for split in ("file", "gap"):
        pipeline = Pipeline().replace(episodes=EpisodesConfig(split=split))
        t0 = time.perf_counter()
        shards = make_plan(find_inputs([str(many)], pipeline), pipeline, per_shard=16, per_part=8)
        t1 = time.perf_counter()
        _inputs(shards)
        t2 = time.perf_counter()
        print(f"# plan of {n} recordings, split {split}: {t1 - t0:.2f} s from indexes, "
              f"{t2 - t1:.2f} s fingerprints; {sum(s.episodes for s in shards)} episodes planned")  # fmt: skip


def _big(tmp: Path, args: argparse.Namespace, counts: list[int]) -> None:
    big = tmp / "big"
    big.mkdir()
    t0 = time.perf_counter()
    frames = make_big_recording(big / "long_episode.mcap", args.big_mb)
    # Two copies, so that two workers have one each.
    shutil.copy(big / "long_episode.mcap", big / "long_episode_2.mcap")
    size = (big / "long_episode.mcap").stat().st_size / 1e6
    print(f"# 2 recordings of {size:.0f} MB ({frames} frames of 1024x1024 noise JPEG each), "
          f"made in {time.perf_counter() - t0:.0f} s")  # fmt: skip
    print("workers  wall_s  peak_rss/worker_MB")
    one_each = argparse.Namespace(**{**vars(args), "batch_size": 1})  # a part per recording
    for w in counts:
        r = relabel_run(big, tmp / "big_out", w, "local", one_each)
        print(f"{w:7d}  {r['wall']:6.1f}  {r['peak_rss_kb'] / 1024:18.0f}", flush=True)
        shutil.rmtree(tmp / "big_out", ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
