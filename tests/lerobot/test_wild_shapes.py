"""Shapes LeRobot datasets take in the wild, each on a dataset written here: where LeRobot reads
such a dataset (a row's frame at ``from_timestamp + timestamp`` within half a frame, features
and tasks as its loader takes them), sketchify reads it too."""

from __future__ import annotations

import json
from pathlib import Path

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from datasets import (
    Spec,
    actions_of,
    edit_episodes_meta,
    frame_pixels,
    write_v3,
    write_v21,
    write_video,
)

from sketchify.cli import main
from sketchify.episodes import read_recording
from sketchify.episodes.reader import inspect_recording
from sketchify.shards import open_shards


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return 99.0 if mse == 0 else float(10 * np.log10(255.0**2 / mse))


def _frames_are(ep, index: int, spec: Spec, first: int = 0, camera: int = 0) -> bool:
    return all(
        psnr(f.rgb(), frame_pixels(index, first + t, camera, spec.size)) > 30 for t, f in enumerate(ep.frames)
    )


def _info(root: Path) -> dict:
    return json.loads((root / "meta/info.json").read_text())


def _set_info(root: Path, info: dict) -> None:
    (root / "meta/info.json").write_text(json.dumps(info))


def _relabel(root: Path, out: Path) -> int:
    return main(["relabel", str(root), str(out), "--goal-mix", "image=1", "--workers", "1"])


def test_rows_that_start_into_their_segment(tmp_path):
    """v3.0 rows whose timestamps start at 2 frames (the writer trimmed the first rows, not the
    video): each row still gets the frame at from_timestamp + timestamp."""
    spec = Spec(episodes=(8, 9), episodes_per_file=2, cameras=("cam",), codec="mpeg4")
    root = write_v3(tmp_path / "demo", spec)
    path = root / "data/chunk-000/file-000.parquet"
    table = pq.read_table(path)
    keep = np.asarray(table.column("frame_index").to_numpy()) >= 2
    pq.write_table(table.filter(keep), path)

    def edit(row: dict) -> None:
        row["length"] -= 2

    edit_episodes_meta(root, edit)
    episodes = read_recording(root)
    assert [len(e) for e in episodes] == [6, 7]
    for i, ep in enumerate(episodes):
        assert _frames_are(ep, i, spec, first=2)
        assert np.array_equal(ep.actions, actions_of(i, spec.episodes[i], 4)[2:])
        assert ep.stamps_ns[0] == round(2 / 30 * 1e6) * 1000


def test_timestamps_on_the_sessions_clock(tmp_path):
    """v2.1 rows stamped from 10 s on, their video's frames stamped alike (pts from 10 s)."""
    spec = Spec(episodes=(5, 6), cameras=("cam",), codec="mpeg4")
    root = write_v21(tmp_path / "demo", spec)
    for ep in range(2):
        path = root / f"data/chunk-000/episode_{ep:06d}.parquet"
        table = pq.read_table(path)
        ts = pa.array(table.column("timestamp").to_numpy() + np.float32(10.0))
        pq.write_table(table.set_column(table.schema.get_field_index("timestamp"), "timestamp", ts), path)
        write_video(root / f"videos/chunk-000/cam/episode_{ep:06d}.mp4", [ep], spec, 0, first_pts=10 * spec.fps)
    episodes = read_recording(root)
    assert [len(e) for e in episodes] == [5, 6]
    assert all(_frames_are(ep, i, spec) for i, ep in enumerate(episodes))
    assert episodes[1].stamps_ns[0] == 10_000_000_000


def test_a_stream_with_a_start_offset_holding_several_episodes(tmp_path):
    """A v3.0 file whose stream starts 3 frames late (a muxer's B-frame delay without an edit
    list): every episode of it is read from its own first frame."""
    spec = Spec(episodes=(5, 6, 4), episodes_per_file=3, cameras=("cam",), codec="mpeg4")
    root = write_v3(tmp_path / "demo", spec)
    video = root / "videos/cam/chunk-000/file-000.mp4"
    write_video(video, [0, 1, 2], spec, 0, first_pts=3)
    with av.open(str(video)) as c:
        assert c.streams.video[0].start_time > 0
    episodes = read_recording(root)
    assert [len(e) for e in episodes] == [5, 6, 4]
    assert all(_frames_are(ep, i, spec) for i, ep in enumerate(episodes))


def _reordered(path: Path) -> bool:
    """Whether the file's packets come in another order than their presentation (B-frames)."""
    with av.open(str(path)) as c:
        pts = [p.pts for p in c.demux(c.streams.video[0]) if p.pts is not None]
    return pts != sorted(pts)


@pytest.mark.parametrize("layout", ["v3.0", "v2.1"])
def test_b_frames(tmp_path, layout):
    """H.264 with B-frames: frames decode out of order and come back in presentation order."""
    spec = Spec(episodes=(9, 12, 10), episodes_per_file=3, cameras=("cam",), codec="h264")
    root = (write_v3 if layout == "v3.0" else write_v21)(tmp_path / "demo", spec)
    files = sorted((root / "videos").rglob("*.mp4"))
    for path in files:  # rewritten with B-frames: 3 between references, a GOP of 6
        eps = [0, 1, 2] if layout == "v3.0" else [int(path.stem.split("_")[1])]
        with av.open(str(path), "w", format="mp4") as c:
            s = c.add_stream("libx264", rate=spec.fps)
            s.width = s.height = spec.size
            s.pix_fmt = "yuv420p"
            s.options = {"crf": "10", "bf": "3", "g": "6", "threads": "1"}
            pts = 0
            for ep in eps:
                for t in range(spec.episodes[ep]):
                    frame = av.VideoFrame.from_ndarray(frame_pixels(ep, t, 0, spec.size), format="rgb24")
                    frame.pts = pts
                    pts += 1
                    for p in s.encode(frame):
                        c.mux(p)
            for p in s.encode():
                c.mux(p)
    assert all(_reordered(p) for p in files)
    episodes = read_recording(root)
    assert [len(e) for e in episodes] == [9, 12, 10]
    assert all(_frames_are(ep, i, spec) for i, ep in enumerate(episodes))


def _image_dataset(tmp_path: Path, cell) -> tuple[Path, list[bytes]]:
    """A v3.0 dataset with an ``image`` camera: one PNG per row, stored as ``cell(png, row)``."""
    import cv2

    spec = Spec(episodes=(3, 4), cameras=(), episodes_per_file=2)
    root = write_v3(tmp_path / "demo", spec)
    path = root / "data/chunk-000/file-000.parquet"
    table = pq.read_table(path)
    eps, frames = table.column("episode_index").to_pylist(), table.column("frame_index").to_pylist()
    pngs = [cv2.imencode(".png", frame_pixels(e, t, 0, 16)[..., ::-1])[1].tobytes() for e, t in zip(eps, frames, strict=True)]
    cells = pa.array(
        [cell(root, png, i) for i, png in enumerate(pngs)], pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    )
    pq.write_table(table.append_column("observation.image", cells), path)
    info = _info(root)
    info["features"]["observation.image"] = {"dtype": "image", "shape": [16, 16, 3], "names": ["height", "width", "channel"]}
    _set_info(root, info)
    return root, pngs


def _path_only(root: Path, png: bytes, i: int) -> dict:
    rel = f"images/observation.image/frame_{i:06d}.png"
    (root / rel).parent.mkdir(parents=True, exist_ok=True)
    (root / rel).write_bytes(png)
    return {"bytes": None, "path": rel}


@pytest.mark.parametrize(
    "cell",
    [lambda root, png, i: {"bytes": png, "path": f"frame_{i:06d}.png"}, _path_only],
    ids=["bytes-and-path", "path-only"],
)
def test_image_features_as_bytes_path_structs(tmp_path, cell):
    root, pngs = _image_dataset(tmp_path, cell)
    episodes = read_recording(root)
    assert [len(e) for e in episodes] == [3, 4]
    assert episodes[1].frames[2].format == "png" and episodes[1].frames[2].data == pngs[3 + 2]
    assert np.array_equal(episodes[1].frames[2].rgb(), frame_pixels(1, 2, 0, 16))


def test_an_image_path_that_is_not_there_fails_its_episode_only(tmp_path):
    root, _ = _image_dataset(tmp_path, _path_only)
    (root / "images/observation.image/frame_000004.png").unlink()  # episode 1, row 1
    out = tmp_path / "out"
    assert _relabel(root, out) == 3
    (failure,) = [json.loads(line) for line in (out / "failures.jsonl").read_text().splitlines()]
    assert failure["episode"] == "demo_000001" and "frame_000004.png: episode 1: observation.image image" in failure["reason"]
    assert [s.key for s in open_shards(out)] == ["demo_000000"]


def test_tasks_given_only_as_task_index(tmp_path):
    """No ``tasks`` in meta/episodes, the tasks as a plain column of tasks.parquet: each
    episode's instruction is its rows' task_index looked up there."""
    spec = Spec(episodes=(3, 4, 5), cameras=("cam",), codec="mpeg4", tasks=("pour", "stir", "serve"))
    root = write_v3(tmp_path / "demo", spec)
    path = root / "meta/episodes/chunk-000/file-000.parquet"
    pq.write_table(pq.read_table(path).drop(["tasks"]), path)
    pq.write_table(pa.table({"task": ["pour", "stir", "serve"], "task_index": [0, 1, 2]}), root / "meta/tasks.parquet")
    assert [e.instruction for e in read_recording(root)] == ["pour", "stir", "serve"]


def test_older_motors_names(tmp_path):
    """``names: {"motors": [...]}`` (LeRobot's older datasets) name the actions and the state."""
    spec = Spec(episodes=(3, 4), cameras=("cam",), codec="mpeg4")
    root = write_v21(tmp_path / "demo", spec)
    info = _info(root)
    info["features"]["action"]["names"] = {"motors": ["shoulder", "elbow", "wrist", "gripper"]}
    info["features"]["observation.state"]["names"] = {"motors": ["q0", "q1", "q2"]}
    _set_info(root, info)
    out = tmp_path / "out"
    assert _relabel(root, out) == 0
    sample = next(iter(open_shards(out)))
    assert sample.meta["action_names"] == ["shoulder", "elbow", "wrist", "gripper"]
    assert sample.meta["state_names"] == ["q0", "q1", "q2"]


def test_no_stats_json(tmp_path):
    """LeRobot computes stats when they are missing; reading needs none of them."""
    spec = Spec(episodes=(3, 4), cameras=("cam",), codec="mpeg4")
    root = write_v3(tmp_path / "demo", spec)
    assert not (root / "meta/stats.json").exists() and (root / "meta/info.json").exists()
    assert [e["frames"] for e in inspect_recording(root)["episodes"]] == [3, 4]
    out = tmp_path / "out"
    assert _relabel(root, out) == 0
    assert [len(s) for s in open_shards(out)] == [3, 4]


@pytest.mark.parametrize("layout", ["v3.0", "v2.1"])
def test_a_camera_key_with_dots_and_slashes(tmp_path, layout):
    """``observation.images.cam/left.rgb``: the video path template makes folders of it."""
    key = "observation.images.cam/left.rgb"
    spec = Spec(episodes=(3, 4), cameras=(key,), codec="mpeg4")
    root = (write_v3 if layout == "v3.0" else write_v21)(tmp_path / "demo", spec)
    assert any("left.rgb" in str(p) for p in (root / "videos").rglob("*.mp4"))
    out = tmp_path / "out"
    assert _relabel(root, out) == 0
    samples = list(open_shards(out))
    assert [len(s) for s in samples] == [3, 4]
    assert samples[0].meta["image"]["topic"] == key
    assert psnr(samples[1].frame_rgb(3), frame_pixels(1, 3, 0, spec.size)) > 30
