"""The issue's first "must show": a LeRobot v3.0 dataset written by another tool.

Written here from LeRobot's v3.0 layout alone, the way LeRobot's own writer leaves it (not with
tests/lerobot/datasets.py nor our exporter): HF-datasets style ``list<float>`` feature columns,
``stats/*`` columns in the episode metadata, the task strings as the pandas index of
``meta/tasks.parquet``, two episode-metadata files, 30 fps H.264 at 56x40, three episodes per
data and video file. It has two cameras and two features named like actions, so the pipeline's
``[source] image_topic`` and ``[actions] field`` choose; one camera's video file of the middle
three episodes is missing. Every episode whose video is there becomes one sample with as many
frames as its ``length`` and the parquet's actions; each missing one is one failures line; exit 3.
"""

from __future__ import annotations

import json
from pathlib import Path

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from sketchify.cli import main
from sketchify.episodes.images import decode_compressed
from sketchify.shards import open_shards

FPS = 30
H, W = 40, 56
LENGTHS = (8, 5, 9, 6, 7, 4, 6)
PER_FILE = 3
CAMERAS = ("observation.images.front", "observation.images.wrist_cam")
TASKS = ("stack the cups", "wipe the table")


def _pixels(ep: int, t: int, cam: int) -> np.ndarray:
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    img = np.stack([30 + 25 * ep + 3 * xx, 50 + 90 * cam + 2 * yy, 220 - 6 * t - xx], axis=-1)
    return np.clip(img, 0, 255).astype(np.uint8)


def _actions(ep: int, n: int) -> np.ndarray:
    return np.round(np.sin(np.arange(n * 4, dtype=np.float32).reshape(n, 4) + ep), 3).astype(np.float32)


def _list_column(values: np.ndarray) -> pa.Array:
    """``list<float>`` as HF datasets writes ``Sequence(float32)`` features."""
    return pa.array([list(map(float, row)) for row in values], pa.list_(pa.float32()))


def _write_video(path: Path, episodes: list[int], cam: int) -> list[tuple[float, float]]:
    path.parent.mkdir(parents=True, exist_ok=True)
    spans, pts = [], 0
    with av.open(str(path), "w", format="mp4") as c:
        s = c.add_stream("libx264", rate=FPS)
        s.width, s.height, s.pix_fmt = W, H, "yuv420p"
        s.options = {"crf": "12", "g": "4", "threads": "1"}
        for ep in episodes:
            spans.append((pts / FPS, (pts + LENGTHS[ep]) / FPS))
            for t in range(LENGTHS[ep]):
                frame = av.VideoFrame.from_ndarray(_pixels(ep, t, cam), format="rgb24")
                frame.pts = pts
                pts += 1
                for p in s.encode(frame):
                    c.mux(p)
        for p in s.encode():
            c.mux(p)
    return spans


def _stats(values: np.ndarray) -> dict[str, list]:
    return {"min": values.min(0).tolist(), "max": values.max(0).tolist(), "mean": values.mean(0).tolist(),
            "std": values.std(0).tolist(), "count": [len(values)]}  # fmt: skip


def write_other_tool_dataset(root: Path, inclusive_end: bool = False) -> Path:
    """``inclusive_end``: ``to_timestamp`` is the segment's last frame's time (some writers),
    not its end (LeRobot's ``from + length / fps``)."""
    meta: list[dict] = []
    index = 0
    for file_index, first in enumerate(range(0, len(LENGTHS), PER_FILE)):
        group = list(range(first, min(first + PER_FILE, len(LENGTHS))))
        spans = {cam: _write_video(root / f"videos/{cam}/chunk-000/file-{file_index:03d}.mp4", group, i)
                 for i, cam in enumerate(CAMERAS)}  # fmt: skip
        cols: dict[str, list] = {k: [] for k in ("actions", "prev_actions", "observation.state", "timestamp",
                                                 "frame_index", "episode_index", "index", "task_index")}  # fmt: skip
        for k, ep in enumerate(group):
            n, acts = LENGTHS[ep], _actions(ep, LENGTHS[ep])
            cols["actions"].append(acts)
            cols["prev_actions"].append(np.vstack([np.zeros((1, 4), np.float32), acts[:-1]]))
            cols["observation.state"].append(np.full((n, 2), ep, np.float32))
            cols["timestamp"].append((np.arange(n) / FPS).astype(np.float32))
            cols["frame_index"].append(np.arange(n))
            cols["episode_index"].append(np.full(n, ep))
            cols["index"].append(np.arange(index, index + n))
            cols["task_index"].append(np.full(n, ep % 2))
            row = {"episode_index": ep, "tasks": [TASKS[ep % 2]], "length": n,
                   "data/chunk_index": 0, "data/file_index": file_index,
                   "dataset_from_index": index, "dataset_to_index": index + n,
                   "meta/episodes/chunk_index": 0, "meta/episodes/file_index": int(ep >= 4)}  # fmt: skip
            for cam in CAMERAS:
                lo, hi = spans[cam][k]
                hi -= 1 / FPS if inclusive_end else 0
                row |= {f"videos/{cam}/chunk_index": 0, f"videos/{cam}/file_index": file_index,
                        f"videos/{cam}/from_timestamp": lo, f"videos/{cam}/to_timestamp": hi}  # fmt: skip
            for stat, value in _stats(acts).items():
                row[f"stats/actions/{stat}"] = value
            meta.append(row)
            index += n
        table = {}
        for key, parts in cols.items():
            values = np.concatenate(parts)
            table[key] = _list_column(values) if values.ndim == 2 else pa.array(values)
        path = root / f"data/chunk-000/file-{file_index:03d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(table), path)
    for meta_file in (0, 1):  # LeRobot starts another episode-metadata file at its size limit
        rows = [r for r in meta if r["meta/episodes/file_index"] == meta_file]
        path = root / f"meta/episodes/chunk-000/file-{meta_file:03d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(rows), path)
    pandas_meta = {"index_columns": ["task"], "column_indexes": [], "columns": []}
    tasks = pa.table({"task_index": list(range(len(TASKS))), "task": list(TASKS)})
    pq.write_table(tasks.replace_schema_metadata({"pandas": json.dumps(pandas_meta)}), root / "meta/tasks.parquet")
    video = {"dtype": "video", "shape": [H, W, 3], "names": ["height", "width", "channels"],
             "info": {"video.height": H, "video.width": W, "video.codec": "h264", "video.pix_fmt": "yuv420p",
                      "video.is_depth_map": False, "video.fps": FPS, "video.channels": 3, "has_audio": False}}  # fmt: skip
    features = {cam: video for cam in CAMERAS}
    features |= {
        "actions": {"dtype": "float32", "shape": [4], "names": ["dx", "dy", "dz", "grip"]},
        "prev_actions": {"dtype": "float32", "shape": [4], "names": None},
        "observation.state": {"dtype": "float32", "shape": [2], "names": ["q0", "q1"]},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        **{k: {"dtype": "int64", "shape": [1], "names": None} for k in ("frame_index", "episode_index", "index", "task_index")},
    }
    info = {
        "codebase_version": "v3.0", "robot_type": "other_arm", "total_episodes": len(LENGTHS),
        "total_frames": sum(LENGTHS), "total_tasks": len(TASKS), "chunks_size": 1000,
        "data_files_size_in_mb": 100, "video_files_size_in_mb": 500, "fps": FPS,
        "splits": {"train": f"0:{len(LENGTHS)}"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": features,
    }  # fmt: skip
    (root / "meta/info.json").write_text(json.dumps(info, indent=4))
    return root


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return 99.0 if mse == 0 else float(10 * np.log10(255.0**2 / mse))


@pytest.mark.parametrize("inclusive_end", [False, True], ids=["end", "last-frame"])
def test_another_tools_v3_dataset_with_missing_videos(tmp_path, inclusive_end):
    root = write_other_tool_dataset(tmp_path / "other_tool", inclusive_end)
    (root / "videos/observation.images.wrist_cam/chunk-000/file-001.mp4").unlink()  # episodes 3, 4, 5
    pipeline = tmp_path / "other.toml"
    pipeline.write_text('[source]\nimage_topic = "observation.images.wrist_cam"\n\n[actions]\nfield = "actions"\n')
    out = tmp_path / "out"
    args = ["relabel", str(root), str(out), "--pipeline", str(pipeline), "--goal-mix", "image=1", "--workers", "1"]
    assert main(args) == 3

    failures = [json.loads(line) for line in (out / "failures.jsonl").read_text().splitlines()]
    assert [f["episode"] for f in failures] == [f"other_tool_{i:06d}" for i in (3, 4, 5)]
    for f in failures:
        assert f["path"] == str(root)
        assert f["reason"].startswith("videos/observation.images.wrist_cam/chunk-000/file-001.mp4: episode ")
        assert "video missing" in f["reason"]

    samples = {s.key: s for s in open_shards(out)}
    assert sorted(samples) == [f"other_tool_{i:06d}" for i in (0, 1, 2, 6)]
    for ep in (0, 1, 2, 6):
        sample = samples[f"other_tool_{ep:06d}"]
        data = pq.read_table(root / f"data/chunk-000/file-{ep // PER_FILE:03d}.parquet").to_pydict()
        rows = [i for i, e in enumerate(data["episode_index"]) if e == ep]
        assert len(sample) == LENGTHS[ep] == len(rows)
        assert np.array_equal(sample.actions, np.array([data["actions"][i] for i in rows], np.float32))
        assert sample.meta["action_names"] == ["dx", "dy", "dz", "grip"]
        assert sample.meta["instruction"] == TASKS[ep % 2]
        stamps = [round(data["timestamp"][i] * 1e6) * 1000 for i in rows]
        assert sample.timestamps.tolist() == stamps
        assert sample.meta["image"]["topic"] == "observation.images.wrist_cam"
        for t in range(LENGTHS[ep]):  # every row's frame of the wrist camera, not the front one's
            assert psnr(decode_compressed(sample.obs[t][1]), _pixels(ep, t, 1)) > 30
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["totals"]["steps"] == sum(LENGTHS[i] for i in (0, 1, 2, 6))


@pytest.mark.parametrize("inclusive_end", [False, True], ids=["end", "last-frame"])
def test_another_tools_dataset_with_both_cameras(tmp_path, inclusive_end):
    """Both cameras into the shards, the wrist camera making the goal: an episode without one
    camera's video is a failure, the others have every row's frame of each camera."""
    root = write_other_tool_dataset(tmp_path / "other_tool", inclusive_end)
    (root / "videos/observation.images.front/chunk-000/file-002.mp4").unlink()  # episode 6
    pipeline = tmp_path / "other.toml"
    pipeline.write_text('[source]\nimage_topics = ["observation.images.front", "observation.images.wrist_cam"]\n'
                        'goal_camera = "wrist_cam"\n\n[actions]\nfield = "actions"\n')  # fmt: skip
    out = tmp_path / "out"
    args = ["relabel", str(root), str(out), "--pipeline", str(pipeline), "--goal-mix", "image=1", "--workers", "1"]
    assert main(args) == 3
    failures = [json.loads(line) for line in (out / "failures.jsonl").read_text().splitlines()]
    assert [f["episode"] for f in failures] == ["other_tool_000006"] and "front" in failures[0]["reason"]
    samples = {s.key: s for s in open_shards(out)}
    assert sorted(samples) == [f"other_tool_{i:06d}" for i in range(6)]
    for ep in range(6):
        sample = samples[f"other_tool_{ep:06d}"]
        assert len(sample) == LENGTHS[ep] and sample.cameras == ("front", "wrist_cam") and sample.goal_camera == "wrist_cam"
        for t in range(LENGTHS[ep]):
            assert psnr(sample.camera_frame_rgb("front", t), _pixels(ep, t, 0)) > 30
            assert psnr(sample.camera_frame_rgb("wrist_cam", t), _pixels(ep, t, 1)) > 30


def test_another_tools_dataset_needs_the_pipeline_to_choose(tmp_path):
    root = write_other_tool_dataset(tmp_path / "other_tool")
    out = tmp_path / "out"
    assert main(["relabel", str(root), str(out), "--goal-mix", "image=1", "--workers", "1"]) != 0
    reasons = [json.loads(line)["reason"] for line in (out / "failures.jsonl").read_text().splitlines()]
    assert any(
        "several camera keys, set source.image_topic to one of: observation.images.front, "
        "observation.images.wrist_cam" in r for r in reasons
    )
