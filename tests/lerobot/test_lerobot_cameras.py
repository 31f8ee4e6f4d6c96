"""Several cameras into the shards: ``obs.<camera>.NNNN.jpg`` members, the sample schema and the
manifest; the goal from ``goal_camera``; the same bytes through ShardWriter; the export writes
each camera as its own video key and reads back."""

from __future__ import annotations

import json
import tarfile
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from datasets import Spec, actions_of, frame_pixels, write_v3

from sketchify.cli import main
from sketchify.pipeline import load_schema
from sketchify.shards import open_shards, read_manifest, write_shard
from sketchify.shards.errors import ShardError
from sketchify.shards.sample import ShardSample

TOML = """
[source]
image_topics = ["observation.images.top", "observation.images.wrist"]
goal_camera = "{goal}"
"""


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return 99.0 if mse == 0 else float(10 * np.log10(255.0**2 / mse))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return write_v3(tmp_path_factory.mktemp("two") / "demo", Spec(codec="mpeg4", episodes=(6, 5, 7)))


def _relabel(root: Path, out: Path, goal: str = "wrist", *extra: str) -> int:
    toml = out.parent / f"{out.name}.toml"
    toml.write_text(TOML.format(goal=goal))
    return main(["relabel", str(root), str(out), "--goal-mix", "image=1", "--workers", "1", "--pipeline", str(toml), *extra])


@pytest.fixture(scope="module")
def shards(dataset, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("shards") / "out"
    assert _relabel(dataset, out) == 0
    return out


def test_every_camera_goes_into_the_shards_with_its_own_frames(shards):
    with tarfile.open(shards / "shard-000000.tar") as tar:
        names = tar.getnames()
    first = [n for n in names if n.startswith("demo_000000.")]
    assert first == [
        "demo_000000.actions.npy", "demo_000000.goal.jpg", "demo_000000.meta.json",
        *[f"demo_000000.obs.top.{i:04d}.jpg" for i in range(6)],
        *[f"demo_000000.obs.wrist.{i:04d}.jpg" for i in range(6)],
        "demo_000000.sketch.png", "demo_000000.state.npy", "demo_000000.timestamps.npy",
    ]  # fmt: skip
    samples = list(open_shards(shards))
    assert [len(s) for s in samples] == [6, 5, 7]
    for e, s in enumerate(samples):
        assert s.cameras == ("top", "wrist") and s.goal_camera == "wrist"
        assert np.array_equal(s.actions, actions_of(e, len(s), 4))
        for t in range(len(s)):
            assert psnr(s.camera_frame_rgb("top", t), frame_pixels(e, t, 0, 32)) > 30
            assert psnr(s.camera_frame_rgb("wrist", t), frame_pixels(e, t, 1, 32)) > 30
        assert s.obs == s.views["wrist"]  # a one-camera reader reads the goal camera's frames
        assert s.goal == s.views["wrist"][-1][1]  # the goal is the goal camera's last frame


def test_sample_schema_and_manifest_name_the_cameras(shards):
    validator = jsonschema.Draft202012Validator(load_schema("shard-sample.schema.json"))
    sample = next(iter(open_shards(shards)))
    validator.validate(sample.meta)
    assert sample.meta["goal_camera"] == "wrist"
    assert [(c["name"], c["topic"], c["width"], c["height"], c["stored_as"]) for c in sample.meta["cameras"]] == [
        ("top", "observation.images.top", 32, 32, "jpg"), ("wrist", "observation.images.wrist", 32, 32, "jpg"),
    ]  # fmt: skip
    assert sample.meta["image"]["topic"] == "observation.images.wrist"
    manifest = read_manifest(shards)
    jsonschema.Draft202012Validator(load_schema("manifest.schema.json")).validate(manifest)
    assert manifest["cameras"] == [{"name": "top", "topic": "observation.images.top"},
                                   {"name": "wrist", "topic": "observation.images.wrist"}]  # fmt: skip
    assert manifest["goal_camera"] == "wrist"


def test_the_goal_camera_makes_the_goal(dataset, tmp_path):
    out = tmp_path / "out"
    assert _relabel(dataset, out, goal="observation.images.top") == 0
    sample = next(iter(open_shards(out)))
    assert sample.goal_camera == "top" and sample.goal == sample.views["top"][-1][1]


def test_shardwriter_writes_the_same_bytes(shards, tmp_path):
    """Relabel's parts and ShardWriter give one shard the same bytes, cameras and all."""
    samples = list(open_shards(shards))
    write_shard(tmp_path / "again.tar", samples)
    assert (tmp_path / "again.tar").read_bytes() == (shards / "shard-000000.tar").read_bytes()


def test_one_workers_bytes_are_twos(dataset, shards, tmp_path):
    out = tmp_path / "out"
    assert _relabel(dataset, out, "wrist", "--workers", "2", "--episodes-per-shard", "64") == 0
    assert (out / "shard-000000.tar").read_bytes() == (shards / "shard-000000.tar").read_bytes()


def test_a_camera_missing_from_the_dataset_fails_with_the_keys(dataset, tmp_path):
    toml = tmp_path / "p.toml"
    toml.write_text('[source]\nimage_topics = ["observation.images.top", "observation.images.side"]\n')
    out = tmp_path / "out"
    assert main(["relabel", str(dataset), str(out), "--goal-mix", "image=1", "--workers", "1", "--pipeline", str(toml)]) == 3
    (failure,) = [json.loads(line) for line in (out / "failures.jsonl").read_text().splitlines()]
    assert "camera key observation.images.side of source.image_topics not in dataset" in failure["reason"]


def test_a_short_video_of_one_camera_cuts_every_cameras_frames(tmp_path):
    from dataclasses import replace

    from datasets import write_video

    spec = Spec(codec="mpeg4", episodes=(6, 9), episodes_per_file=1)
    root = write_v3(tmp_path / "demo", spec)
    write_video(root / "videos/observation.images.top/chunk-000/file-001.mp4", [1], replace(spec, episodes=(6, 7)), 0)
    out = tmp_path / "out"
    assert _relabel(root, out) == 0
    sample = [s for s in open_shards(out)][1]
    assert len(sample) == 7 and len(sample.views["top"]) == len(sample.views["wrist"]) == 7
    assert sample.meta["episode_meta"]["dropped_no_frame"] == 2
    assert read_manifest(out)["totals"]["dropped_no_frame"] == 2


def test_samples_with_mismatched_cameras_are_refused():
    frames = (("jpg", b"\xff\xd8"),) * 2
    base = {"key": "k", "meta": {}, "goal": b"", "sketch": b"", "actions": np.zeros((2, 1), np.float32),
            "timestamps": np.zeros(2, np.int64), "obs": ()}  # fmt: skip
    with pytest.raises(ShardError, match="different frame counts"):
        ShardSample(**base, views={"a": frames, "b": frames[:1]}, goal_camera="a")
    with pytest.raises(ShardError, match="goal camera 'c' not among its cameras"):
        ShardSample(**base, views={"a": frames, "b": frames}, goal_camera="c")
    with pytest.raises(ShardError, match=r"camera name 'a\.b' is not safe"):
        ShardSample(**base, views={"a.b": frames, "b": frames}, goal_camera="b")


def test_export_writes_each_camera_and_reads_back(shards, tmp_path):
    dest = tmp_path / "ds"
    assert main(["export", "lerobot", str(shards), str(dest), "--goal", "sketch"]) == 0
    info = json.loads((dest / "meta/info.json").read_text())
    videos = sorted(k for k, f in info["features"].items() if f["dtype"] == "video")
    assert videos == ["observation.images.goal_sketch", "observation.images.top", "observation.images.wrist"]
    assert info["sketchify"]["export"]["camera_key"] == "observation.images.wrist"
    assert set(json.loads((dest / "meta/stats.json").read_text())) == set(info["features"])
    again = tmp_path / "again"
    assert _relabel(dest, again) == 0  # the export read as a dataset with the same two cameras
    before, after = list(open_shards(shards)), list(open_shards(again))
    assert [s.key for s in after] == [s.key for s in before]
    for a, b in zip(before, after, strict=True):
        assert np.array_equal(a.actions, b.actions) and np.array_equal(a.timestamps, b.timestamps)
        for cam in ("top", "wrist"):
            assert min(psnr(a.camera_frame_rgb(cam, t), b.camera_frame_rgb(cam, t)) for t in range(len(a))) > 30


def test_inspect_names_the_chosen_cameras(dataset, tmp_path):
    from sketchify.episodes.reader import inspect_recording
    from sketchify.pipeline import pipeline_from_dict

    pipe = pipeline_from_dict({"source": {"image_topics": ["observation.images.top", "observation.images.wrist"], "goal_camera": "wrist"}})
    entry = inspect_recording(dataset, pipe)
    assert entry["error"] is None and not entry["warnings"]
    assert entry["lerobot"]["cameras"] == ["observation.images.top", "observation.images.wrist"]
    assert entry["lerobot"]["camera"] == "observation.images.wrist"
    assert [e["frames"] for e in entry["episodes"]] == [6, 5, 7]
