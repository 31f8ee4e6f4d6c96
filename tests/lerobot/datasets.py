"""Small LeRobot datasets written here with pyarrow and PyAV (not with sketchify's exporter), in
the v3.0 and v2.1 layouts, as other tools write them: several episodes per file, two cameras."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

CODECS = {"h264": "libx264", "mpeg4": "mpeg4", "av1": "libsvtav1"}


@dataclass(frozen=True)
class Spec:
    episodes: tuple[int, ...] = (6, 5, 7)  # lengths
    fps: int = 30
    size: int = 32
    cameras: tuple[str, ...] = ("observation.images.top", "observation.images.wrist")
    action_key: str = "action"
    action_names: tuple[str, ...] = ("x", "y", "z", "grip")
    state: bool = True
    codec: str = "h264"
    episodes_per_file: int = 2  # v3.0: data and video files hold this many episodes
    tasks: tuple[str, ...] = ("push the red block", "open the drawer")
    extra: dict = field(default_factory=dict)


def frame_pixels(episode: int, t: int, camera: int, size: int) -> np.ndarray:
    """A smooth, distinct picture per (episode, frame, camera): survives lossy coding."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    img = np.empty((size, size, 3), np.float32)
    img[..., 0] = 40 + 30 * episode + 4 * t + xx * 2
    img[..., 1] = 60 + 60 * camera + yy * 2
    img[..., 2] = 200 - 5 * t - xx
    return np.clip(img, 0, 255).astype(np.uint8)


def actions_of(episode: int, length: int, dim: int) -> np.ndarray:
    t = np.arange(length, dtype=np.float32)[:, None]
    d = np.arange(dim, dtype=np.float32)[None, :]
    return (0.01 * (episode + 1) * t + 0.1 * d).astype(np.float32)


def _features(spec: Spec) -> dict:
    feats: dict = {}
    for cam in spec.cameras:
        feats[cam] = {
            "dtype": "video",
            "shape": [spec.size, spec.size, 3],
            "names": ["height", "width", "channels"],
            "info": {"video.codec": spec.codec, "video.pix_fmt": "yuv420p", "video.fps": spec.fps,
                     "video.height": spec.size, "video.width": spec.size},
        }  # fmt: skip
    feats[spec.action_key] = {"dtype": "float32", "shape": [len(spec.action_names)], "names": list(spec.action_names)}
    if spec.state:
        feats["observation.state"] = {"dtype": "float32", "shape": [3], "names": ["j0", "j1", "j2"]}
    for name in ("timestamp",):
        feats[name] = {"dtype": "float32", "shape": [1], "names": None}
    for name in ("frame_index", "episode_index", "index", "task_index"):
        feats[name] = {"dtype": "int64", "shape": [1], "names": None}
    return feats


def _rows(spec: Spec, episode: int, start: int) -> dict:
    n = spec.episodes[episode]
    dim = len(spec.action_names)
    cols = {
        spec.action_key: actions_of(episode, n, dim),
        "timestamp": (np.arange(n) / spec.fps).astype(np.float32),
        "frame_index": np.arange(n, dtype=np.int64),
        "episode_index": np.full(n, episode, np.int64),
        "index": np.arange(start, start + n, dtype=np.int64),
        "task_index": np.full(n, episode % len(spec.tasks), np.int64),
    }
    if spec.state:
        cols["observation.state"] = np.tile(np.float32([episode, 1, 2]), (n, 1))
    return cols


def _table(columns: list[dict]) -> pa.Table:
    out = {}
    for key in columns[0]:
        values = np.concatenate([c[key] for c in columns])
        if values.ndim == 2:
            flat = pa.array(values.reshape(-1))
            out[key] = pa.FixedSizeListArray.from_arrays(flat, values.shape[1])
        else:
            out[key] = pa.array(values)
    return pa.table(out)


def write_video(
    path: Path, episodes: list[int], spec: Spec, camera: int, first_pts: int = 0, skip: frozenset[int] = frozenset()
) -> list[tuple[float, float]]:
    """Episodes back to back in one mp4; their (from, to) timestamps (counted from the first
    frame; ``first_pts`` > 0 starts the stream late, as some muxers do). ``skip``: frame numbers
    of the file that are left out (the time goes on: a hole in the video)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    spans = []
    with av.open(str(path), "w", format="mp4") as c:
        s = c.add_stream(CODECS[spec.codec], rate=spec.fps)
        s.width = s.height = spec.size
        s.pix_fmt = "yuv420p"
        if spec.codec == "h264":
            s.options = {"crf": "10", "threads": "1"}
        elif spec.codec == "av1":
            s.options = {"crf": "20", "preset": "10"}
        else:
            s.codec_context.bit_rate = 2_000_000
        pts = 0
        for ep in episodes:
            n = spec.episodes[ep]
            spans.append((pts / spec.fps, (pts + n) / spec.fps))
            for t in range(n):
                frame = av.VideoFrame.from_ndarray(frame_pixels(ep, t, camera, spec.size), format="rgb24")
                frame.pts = pts + first_pts
                pts += 1
                if frame.pts - first_pts in skip:
                    continue
                for p in s.encode(frame):
                    c.mux(p)
        for p in s.encode():
            c.mux(p)
    return spans


def write_v3(root: Path, spec: Spec = Spec()) -> Path:
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True, exist_ok=True)
    n_eps = len(spec.episodes)
    groups = [list(range(i, min(i + spec.episodes_per_file, n_eps))) for i in range(0, n_eps, spec.episodes_per_file)]
    meta_rows: list[dict] = []
    start = 0
    for file_index, group in enumerate(groups):
        cols = []
        for ep in group:
            cols.append(_rows(spec, ep, start))
            meta_rows.append({
                "episode_index": ep, "tasks": [spec.tasks[ep % len(spec.tasks)]], "length": spec.episodes[ep],
                "data/chunk_index": 0, "data/file_index": file_index,
                "dataset_from_index": start, "dataset_to_index": start + spec.episodes[ep],
            })  # fmt: skip
            start += spec.episodes[ep]
        path = root / f"data/chunk-000/file-{file_index:03d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(_table(cols), path)
        for cam_i, cam in enumerate(spec.cameras):
            vpath = root / f"videos/{cam}/chunk-000/file-{file_index:03d}.mp4"
            for ep, (a, b) in zip(group, write_video(vpath, group, spec, cam_i), strict=True):
                row = meta_rows[ep]
                row.update({f"videos/{cam}/chunk_index": 0, f"videos/{cam}/file_index": file_index,
                            f"videos/{cam}/from_timestamp": a, f"videos/{cam}/to_timestamp": b})  # fmt: skip
    pq.write_table(pa.Table.from_pylist(meta_rows), root / "meta/episodes/chunk-000/file-000.parquet")
    pq.write_table(
        pa.table({"task_index": list(range(len(spec.tasks))), "__index_level_0__": list(spec.tasks)}),
        root / "meta/tasks.parquet",
    )
    info = {
        "codebase_version": "v3.0", "robot_type": "test", "fps": spec.fps,
        "total_episodes": n_eps, "total_frames": sum(spec.episodes), "total_tasks": len(spec.tasks),
        "chunks_size": 1000, "data_files_size_in_mb": 100, "video_files_size_in_mb": 200,
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": _features(spec), "splits": {"train": f"0:{n_eps}"}, **spec.extra,
    }  # fmt: skip
    (root / "meta/info.json").write_text(json.dumps(info, indent=2))
    return root


def write_v21(root: Path, spec: Spec = Spec()) -> Path:
    (root / "meta").mkdir(parents=True, exist_ok=True)
    start = 0
    eps, tasks = [], []
    for ep, n in enumerate(spec.episodes):
        pq.write_table(_table([_rows(spec, ep, start)]), _mk(root / f"data/chunk-000/episode_{ep:06d}.parquet"))
        for cam_i, cam in enumerate(spec.cameras):
            write_video(root / f"videos/chunk-000/{cam}/episode_{ep:06d}.mp4", [ep], spec, cam_i)
        eps.append({"episode_index": ep, "tasks": [spec.tasks[ep % len(spec.tasks)]], "length": n})
        start += n
    tasks = [{"task_index": i, "task": t} for i, t in enumerate(spec.tasks)]
    (root / "meta/episodes.jsonl").write_text("".join(json.dumps(e) + "\n" for e in eps))
    (root / "meta/tasks.jsonl").write_text("".join(json.dumps(t) + "\n" for t in tasks))
    info = {
        "codebase_version": "v2.1", "robot_type": "test", "fps": spec.fps, "chunks_size": 1000,
        "total_episodes": len(spec.episodes), "total_frames": sum(spec.episodes), "total_chunks": 1,
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
        "features": _features(spec), "splits": {"train": f"0:{len(spec.episodes)}"},
    }  # fmt: skip
    (root / "meta/info.json").write_text(json.dumps(info, indent=2))
    return root


def _mk(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def edit_episodes_meta(root: Path, edit) -> None:
    """Rewrite a v3.0 dataset's ``meta/episodes`` rows with ``edit(row)`` (in place)."""
    path = root / "meta/episodes/chunk-000/file-000.parquet"
    rows = pq.read_table(path).to_pylist()
    for row in rows:
        edit(row)
    pq.write_table(pa.Table.from_pylist(rows), path)


def inclusive_ends(root: Path, spec: Spec) -> None:
    """``to_timestamp`` as the last frame's time (some writers), not the segment's end (LeRobot)."""

    def edit(row: dict) -> None:
        for cam in spec.cameras:
            row[f"videos/{cam}/to_timestamp"] -= 1 / spec.fps

    edit_episodes_meta(root, edit)
