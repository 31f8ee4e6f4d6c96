"""Shards -> LeRobot v3.0 -> read back: loadable from the format's description, deterministic,
and a relabel -> export -> read -> relabel round trip that keeps actions, stamps and instructions."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import av
import numpy as np
import pyarrow.parquet as pq
import pytest

from sketchify.cli import main
from sketchify.export import ExportConfig, ExportError, export_lerobot
from sketchify.export import stats as st
from sketchify.export.lerobot import GOAL_IMAGE, GOAL_SKETCH
from sketchify.shards import open_shards

REPO = Path(__file__).resolve().parents[2]
KEYS = ("observation.images.top", "observation.images.goal_image", "observation.images.goal_sketch")


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return 99.0 if mse == 0 else float(10 * np.log10(255.0**2 / mse))


def _relabel(inputs: Path, out: Path) -> int:
    return main(["relabel", str(inputs), str(out), "--goal-mix", "image=1", "--workers", "1"])


@pytest.fixture(scope="module")
def example_shards(tmp_path_factory) -> Path:
    """The bundled examples relabelled (raw goals: no translator needed)."""
    out = tmp_path_factory.mktemp("shards") / "out"
    assert _relabel(REPO / "examples" / "bags", out) == 0
    return out


@pytest.fixture(scope="module")
def small_shards(tmp_path_factory) -> Path:
    """Two of the bundled examples (24 frames each, two image sizes), relabelled."""
    bags = tmp_path_factory.mktemp("bags")
    for name in ("push_red_left.bag", "push_yellow_down.mcap"):
        (bags / name).write_bytes((REPO / "examples" / "bags" / name).read_bytes())
    out = tmp_path_factory.mktemp("small") / "out"
    assert _relabel(bags, out) == 0
    return out


@pytest.fixture(scope="module")
def exported(example_shards, tmp_path_factory) -> Path:
    dest = tmp_path_factory.mktemp("lerobot") / "ds"
    export_lerobot(ExportConfig(str(example_shards), str(dest), progress=False))
    return dest


def _load(root: Path) -> list[dict]:
    """A loader written from LeRobot's v3.0 description alone: info.json's templates, the
    episodes' global index ranges and each video key's [from, to) timestamps."""
    info = json.loads((root / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    fps = info["fps"]
    videos = [k for k, f in info["features"].items() if f["dtype"] == "video"]
    rows = []
    for path in sorted((root / "meta/episodes").glob("chunk-*/file-*.parquet")):
        rows += pq.read_table(path).to_pylist()
    tasks = dict(zip(*pq.read_table(root / "meta/tasks.parquet").to_pydict().values(), strict=True))
    episodes = []
    for row in rows:
        data = root / info["data_path"].format(chunk_index=row["data/chunk_index"], file_index=row["data/file_index"])
        table = pq.read_table(data).to_pydict()
        sel = [i for i, g in enumerate(table["index"]) if row["dataset_from_index"] <= g < row["dataset_to_index"]]
        assert len(sel) == row["length"]
        ep = {"row": row, "action": np.array([table["action"][i] for i in sel], np.float32),
              "timestamp": np.array([table["timestamp"][i] for i in sel]),
              "task": tasks[table["task_index"][sel[0]]] if isinstance(next(iter(tasks)), int) else None}  # fmt: skip
        for key in videos:
            p = f"videos/{key}/"
            path = root / info["video_path"].format(video_key=key, chunk_index=row[p + "chunk_index"], file_index=row[p + "file_index"])
            lo, hi = row[p + "from_timestamp"], row[p + "to_timestamp"]
            with av.open(str(path)) as c:
                frames = [f for f in c.decode(c.streams.video[0]) if lo - 0.5 / fps <= f.time < hi - 0.5 / fps]
            times = np.array([f.time for f in frames]) - lo
            assert np.allclose(times, ep["timestamp"], atol=1e-4)  # LeRobot's tolerance_s
            ep[key] = [f.to_ndarray(format="rgb24") for f in frames]
        episodes.append(ep)
    return episodes


def test_examples_export_loads_from_the_format_description(example_shards, exported):
    samples = list(open_shards(example_shards))
    episodes = _load(exported)
    assert len(episodes) == len(samples) >= 2
    for sample, ep in zip(samples, episodes, strict=True):
        assert ep["row"]["sketchify/key"] == sample.key and ep["row"]["tasks"] == [sample.meta["instruction"]]
        assert np.array_equal(ep["action"], sample.actions)
        assert len(ep["observation.images.top"]) == len(sample)
        h, w = ep["row"]["sketchify/height"], ep["row"]["sketchify/width"]
        assert psnr(ep["observation.images.top"][5][:h, :w], sample.frame_rgb(5)) > 35
        for frame in ep["observation.images.goal_image"]:  # the goal on every frame
            assert psnr(frame[:h, :w], sample.goal_rgb()) > 35
        assert psnr(ep["observation.images.goal_sketch"][0][:h, :w], sample.sketch_rgb()) > 30
    info = json.loads((exported / "meta/info.json").read_text())
    assert info["total_frames"] == sum(len(s) for s in samples)
    assert info["fps"] == round(1e9 / np.median(np.diff(samples[0].timestamps)))  # 5 Hz simulator
    stats = json.loads((exported / "meta/stats.json").read_text())
    actions = np.concatenate([s.actions for s in samples])
    assert stats["action"]["count"] == [len(actions)]
    assert np.allclose(stats["action"]["mean"], actions.mean(0), atol=1e-5)
    assert np.allclose(stats["action"]["std"], actions.std(0), atol=1e-4)
    assert set(stats["observation.images.top"]) == {"min", "max", "mean", "std", "count", *st.QUANTILE_KEYS}
    assert np.array(stats["observation.images.goal_sketch"]["mean"]).shape == (3, 1, 1)


def _digests(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("vcodec", ["h264", "av1", "mpeg4"])
def test_round_trip_and_same_bytes(small_shards, tmp_path, vcodec):
    dest, again = tmp_path / "ds", tmp_path / "again"
    for where in (dest, again):
        assert main(["export", "lerobot", str(small_shards), str(where), "--vcodec", vcodec]) == 0
    assert _digests(again) == _digests(dest)  # same shards, same bytes
    out = tmp_path / "relabelled"
    assert _relabel(dest, out) == 0
    before = {s.key: s for s in open_shards(small_shards)}
    after = {s.key: s for s in open_shards(out)}
    assert sorted(after) == sorted(before)
    worst = 99.0
    for key, a in before.items():
        b = after[key]
        assert np.array_equal(a.actions, b.actions) and np.array_equal(a.timestamps, b.timestamps)
        assert np.array_equal(a.state, b.state) if a.state is not None else b.state is None
        assert a.meta["instruction"] == b.meta["instruction"]
        worst = min(worst, *(psnr(a.frame_rgb(i), b.frame_rgb(i)) for i in range(len(a))))
    assert worst >= 35.0, f"{vcodec}: worst frame {worst:.1f} dB"


def test_dest_with_files_is_refused(small_shards, tmp_path):
    (tmp_path / "ds").mkdir()
    (tmp_path / "ds" / "keep.txt").write_text("mine")
    with pytest.raises(ExportError, match="exists and is not empty"):
        export_lerobot(ExportConfig(str(small_shards), str(tmp_path / "ds"), progress=False))
    assert (tmp_path / "ds" / "keep.txt").read_text() == "mine"
    with pytest.raises(SystemExit) as exit_info:  # argparse's usage error
        main(["export", "lerobot", str(small_shards), str(tmp_path / "ds"), "--vcodec", "vp9"])
    assert exit_info.value.code == 2
    assert main(["export", "lerobot", str(small_shards), str(tmp_path / "ds")]) == 1


def test_stats_follow_lerobot():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(5000, 2))
    s = st.vector_stats(x)
    assert np.allclose(s["mean"], x.mean(0)) and np.allclose(s["std"], x.std(0))
    ranked = np.sort(x, axis=0)
    for q, key in zip(st.QUANTILES, st.QUANTILE_KEYS, strict=True):
        k = int(q * len(x))  # the histogram estimate lies among the samples ranked near q * n
        assert np.all((ranked[k - 2] <= s[key]) & (s[key] <= ranked[k + 2])), key
    parts = [st.vector_stats(x[:1000]), st.vector_stats(x[1000:])]
    agg = st.aggregate(parts)
    assert np.allclose(agg["mean"], x.mean(0)) and np.allclose(agg["std"], x.std(0))
    assert agg["count"].tolist() == [5000]
    assert np.all(agg["q01"] <= np.minimum(parts[0]["q01"], parts[1]["q01"]) + 1e-12)
    img = rng.integers(0, 256, size=(4, 8, 8, 3), dtype=np.uint8)
    s = st.image_stats(list(img))
    assert s["mean"].shape == (3, 1, 1) and s["count"].tolist() == [4]
    assert np.allclose(s["mean"].reshape(3), img.reshape(-1, 3).mean(0) / 255)


def test_files_roll_over_at_the_size_and_chunk_limits(example_shards, tmp_path):
    """Tiny limits: every episode opens a new data file (and video file, as the encoder's
    output allows), every 3 files a new chunk;
    both the description-based loader and our reader still find every episode."""
    dest = tmp_path / "ds"
    config = ExportConfig(str(example_shards), str(dest), chunks_size=3, data_files_size_in_mb=0.001,
                          video_files_size_in_mb=0.001, progress=False)  # fmt: skip
    summary = export_lerobot(config)
    n = summary.episodes
    assert len(list((dest / "data").rglob("*.parquet"))) == n
    # a video file is checked before each episode against the bytes the encoder has given out
    # (x264 holds its lookahead back), so at this limit it closes every episode or two
    videos = list((dest / "videos/observation.images.top").rglob("*.mp4"))
    assert n // 2 <= len(videos) <= n and (dest / "videos/observation.images.top/chunk-001").is_dir()
    assert (dest / "data/chunk-001/file-000.parquet").is_file()  # file 3 = chunk 1, file 0
    episodes = _load(dest)
    assert [e["row"]["data/chunk_index"] * 3 + e["row"]["data/file_index"] for e in episodes] == list(range(n))
    from sketchify.episodes import read_recording

    samples = list(open_shards(example_shards))
    back = read_recording(dest)
    assert [e.id for e in back] == [s.key for s in samples]
    assert all(np.array_equal(e.actions, s.actions) for e, s in zip(back, samples, strict=True))


GOALS = {"sketch": {GOAL_SKETCH}, "image": {GOAL_IMAGE}, "both": {GOAL_IMAGE, GOAL_SKETCH}}


@pytest.mark.parametrize("goal", sorted(GOALS))
def test_goal_writes_only_the_chosen_goal_keys(small_shards, tmp_path, goal):
    """``--goal sketch`` gives a sketch-only training set: no goal image anywhere (features,
    videos, episode columns, stats), and the dataset still loads from the format's description."""
    dest = tmp_path / "ds"
    assert main(["export", "lerobot", str(small_shards), str(dest), "--goal", goal]) == 0
    info = json.loads((dest / "meta/info.json").read_text())
    want = {"observation.images.top"} | GOALS[goal]
    assert {k for k, f in info["features"].items() if f["dtype"] == "video"} == want
    assert {p.name for p in (dest / "videos").iterdir()} == want
    absent = {GOAL_IMAGE, GOAL_SKETCH} - GOALS[goal]
    columns = pq.read_schema(next((dest / "meta/episodes").rglob("*.parquet"))).names
    assert not [c for c in columns if any(c.startswith((f"videos/{k}/", f"stats/{k}/")) for k in absent)]
    assert set(json.loads((dest / "meta/stats.json").read_text())) == set(info["features"])
    assert set(info["sketchify"]["goal_keys"].values()) == GOALS[goal]
    samples = list(open_shards(small_shards))
    episodes = _load(dest)
    assert [len(e["observation.images.top"]) for e in episodes] == [len(s) for s in samples]
    for sample, ep in zip(samples, episodes, strict=True):
        h, w = ep["row"]["sketchify/height"], ep["row"]["sketchify/width"]
        if GOAL_SKETCH in want:
            assert psnr(ep[GOAL_SKETCH][-1][:h, :w], sample.sketch_rgb()) > 30
        if GOAL_IMAGE in want:
            assert psnr(ep[GOAL_IMAGE][-1][:h, :w], sample.goal_rgb()) > 35


def _policy_features(features: dict) -> dict[str, tuple[str, tuple[int, ...]]]:
    """LeRobot's ``dataset_to_policy_features``, written from its description: cameras are
    VISUAL (C, H, W) from (H, W, C) with names [..., "channels"], ``observation.*`` STATE,
    ``action`` ACTION; the bookkeeping columns are no policy feature."""
    out = {}
    for key, ft in features.items():
        shape = tuple(ft["shape"])
        if ft["dtype"] in ("image", "video"):
            assert len(shape) == 3 and ft["names"][2] in ("channel", "channels"), key
            out[key] = ("VISUAL", (shape[2], shape[0], shape[1]))
        elif key == "observation.environment_state":
            out[key] = ("ENV", shape)
        elif key.startswith("observation"):
            out[key] = ("STATE", shape)
        elif key.startswith("action"):
            out[key] = ("ACTION", shape)
    return out


@pytest.fixture(scope="module")
def state_shards(tmp_path_factory) -> Path:
    """Shards with ``observation.state`` (ACT's robot state), relabelled from a dataset the
    tests write."""
    from datasets import Spec, write_v3

    root = write_v3(tmp_path_factory.mktemp("state") / "demo", Spec(cameras=("cam",), codec="mpeg4"))
    out = tmp_path_factory.mktemp("state_shards") / "out"
    assert _relabel(root, out) == 0
    return out


@pytest.mark.parametrize("goal", ["sketch", "both"])
def test_exported_features_are_what_lerobots_policies_expect(state_shards, tmp_path, goal):
    """What ACT (and LeRobot's other policies) read from a dataset's metadata: image inputs as
    video keys under ``observation.images.``, ``observation.state`` and ``action`` with one
    name per dimension, and mean/std/min/max stats for every feature they normalise (checked
    without installing lerobot, a multi-GB install)."""
    dest = tmp_path / "ds"
    export_lerobot(ExportConfig(str(state_shards), str(dest), goal=goal, progress=False))
    info = json.loads((dest / "meta/info.json").read_text())
    stats = json.loads((dest / "meta/stats.json").read_text())
    policy = _policy_features(info["features"])
    visual = sorted(k for k, (kind, _) in policy.items() if kind == "VISUAL")
    assert visual == sorted({"observation.images.top"} | GOALS[goal])
    assert all(k.startswith("observation.images.") for k in visual)
    assert {k for k, (kind, _) in policy.items() if kind == "STATE"} == {"observation.state"}
    assert {k for k, (kind, _) in policy.items() if kind == "ACTION"} == {"action"}
    for key in ("observation.state", "action"):
        ft = info["features"][key]
        assert ft["dtype"] == "float32" and len(ft["names"]) == ft["shape"][0] and all(isinstance(n, str) for n in ft["names"])
    for key, (kind, shape) in policy.items():
        for stat in ("mean", "std", "min", "max"):
            value = np.asarray(stats[key][stat], np.float64)
            assert value.shape == ((shape[0], 1, 1) if kind == "VISUAL" else shape), (key, stat)
            assert np.all(np.isfinite(value))
        if kind == "VISUAL":  # pixels scaled to [0, 1], as LeRobot's image stats are
            assert np.min(stats[key]["min"]) >= 0 and np.max(stats[key]["max"]) <= 1
    assert set(stats) == set(info["features"])
