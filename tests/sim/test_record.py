"""Recordings of expert episodes read back through our readers exactly; same seed, same bytes."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pybullet")

from sketchify.episodes import read_recording
from sketchify.pipeline import load_pipeline
from sketchify.sim.record import RecordConfig, record_episode
from sketchify.sim.skills import ACTION_NAMES

PIPELINE = Path(__file__).parents[2] / "pipelines" / "sim.toml"


def _digest(path: Path) -> str:
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    h = hashlib.sha256()
    for f in files:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


@pytest.mark.parametrize("fmt", ["mcap", "ros1", "ros2"])
def test_recording_round_trips_through_readers(tmp_path, fmt):
    frames = []
    import sketchify.sim.record as rec

    orig = rec.encode_jpeg

    def spy(rgb, q):
        data = orig(rgb, q)
        frames.append(data)
        return data

    rec.encode_jpeg = spy
    try:
        res = record_episode("close_drawer", 0, tmp_path, RecordConfig(image_size=32, fmt=fmt))
    finally:
        rec.encode_jpeg = orig
    assert res.success and res.path is not None
    assert Path(res.path).name.startswith("close_drawer-0")
    (episode,) = read_recording(res.path, load_pipeline(PIPELINE))
    assert episode.id == "close_drawer-0"
    assert episode.instruction == res.instruction
    assert episode.action_names == ACTION_NAMES
    assert [f.data for f in episode.frames] == frames
    assert episode.actions.shape == (len(frames), 11)
    assert episode.actions[-1, 10] == 1.0
    steps = np.diff(episode.stamps_ns)
    assert np.all(steps == 200_000_000)  # 5 Hz header stamps


@pytest.mark.parametrize("fmt", ["mcap", "ros2", "ros1"])
def test_same_seed_same_bytes(tmp_path, fmt):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    config = RecordConfig(image_size=32, fmt=fmt)
    a = record_episode("close_drawer", 2, tmp_path / "a", config)
    b = record_episode("close_drawer", 2, tmp_path / "b", config)
    assert a.success and b.success
    assert _digest(Path(a.path)) == _digest(Path(b.path))
    c = record_episode("close_drawer", 3, tmp_path / "a", config)  # and another seed differs
    assert _digest(Path(c.path)) != _digest(Path(a.path))


def test_object_poses_topic_is_json(tmp_path):
    from mcap_ros2.reader import read_ros2_messages

    res = record_episode("open_drawer", 2, tmp_path, RecordConfig(image_size=32))
    msgs = [m for m in read_ros2_messages(res.path, topics=["/object_poses"])]
    state = json.loads(msgs[-1].ros_msg.data)
    assert set(state["drawers"]) == {"bottom", "middle", "top"}
    assert max(state["drawers"].values()) >= 0.12


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_a_dead_record_worker_is_an_error_not_a_hang(tmp_path):
    import subprocess
    import sys

    from procs import kill_a_spawned_worker

    cmd = [sys.executable, "-m", "sketchify", "sim", "record", "--task", "knock_over", "--episodes", "6",
           "--image-size", "32", "--workers", "2", "--out", str(tmp_path / "demos")]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    err = kill_a_spawned_worker(proc)
    assert proc.returncode == 1 and "died" in err, err
