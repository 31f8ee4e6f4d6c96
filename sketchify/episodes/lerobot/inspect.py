"""``inspect --json`` of a dataset, from its metadata and parquet rows only."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sketchify.episodes.errors import RecordingError
from sketchify.episodes.lerobot.choice import choose, feature_names
from sketchify.episodes.lerobot.errors import EpisodeFailure
from sketchify.episodes.lerobot.metadata import KEY_COLUMN, STAMP_COLUMN, LeRobotDataset
from sketchify.episodes.lerobot.rows import Tables, episode_rows
from sketchify.episodes.model import safe_id
from sketchify.pipeline import Pipeline


def inspect_dataset(entry: dict[str, Any], root: Path, pipeline: Pipeline) -> None:
    """Fill the ``inspect --json`` entry of a dataset from its metadata and parquet rows only."""
    ds = LeRobotDataset(root)
    entry["format"] = "lerobot"
    entry["profile"] = ds.version
    total = sum(e.length for e in ds.episodes)
    entry["duration_s"] = round(total / ds.fps, 6)
    entry["topics"] = [
        {"name": k, "type": _feature_type(f), "count": total, "encoding": "lerobot"}
        for k, f in sorted(ds.features.items())
    ]
    entry["images"] = [_camera_entry(ds, k) for k in ds.cameras]
    choice = choose(ds, pipeline)
    entry["lerobot"] = {
        "codebase_version": ds.version,
        "fps": ds.fps,
        "camera_keys": ds.cameras,
        "features": {k: {"dtype": f.get("dtype"), "shape": f.get("shape")} for k, f in ds.features.items()},
        "total_episodes": len(ds.episodes),
        "camera": choice.camera,
        "action_feature": choice.action,
    }
    if choice.cameras:  # several cameras chosen; ``camera`` makes the goal
        entry["lerobot"]["cameras"] = list(choice.cameras)
    if choice.camera is not None:
        entry["image"] = _camera_entry(ds, choice.camera)
    problems = [e for e in (choice.camera_error, choice.action_error) if e is not None]
    if problems:
        entry["warnings"].extend(str(e) for e in problems[1:])
        raise problems[0]
    tables = Tables(["timestamp", "episode_index", "frame_index", "task_index", STAMP_COLUMN, choice.action or "", choice.state or ""])
    base = safe_id(root.resolve().name)
    for ep in ds.episodes:
        try:
            rows = episode_rows(ds, ep, choice, tables)
        except EpisodeFailure as err:
            entry["warnings"].append(str(err))
            continue
        for key, span in ep.videos.items():
            if not span.path.is_file():
                entry["warnings"].append(f"{span.path}: episode {ep.index}: video {key} missing")
        instruction = pipeline.language.text or (ep.tasks[0] if ep.tasks else ds.tasks.get(rows.task_index or 0))
        key = ep.extra.get(KEY_COLUMN)
        entry["episodes"].append({
            "id": key if isinstance(key, str) and key else f"{base}_{ep.index:06d}",
            "frames": int(rows.stamps_ns.size),
            "action_dim": int(rows.actions.shape[1]),
            "start_ns": int(rows.stamps_ns[0]),
            "end_ns": int(rows.stamps_ns[-1]),
            "instruction": instruction,
            "action_names": list(feature_names(ds, choice.action or "", rows.actions.shape[1], "a")),
            "state_dim": None if rows.state is None else int(rows.state.shape[1]),
            "dropped_frames": 0,
            "episode_index": ep.index,
        })  # fmt: skip
    if not entry["episodes"]:
        raise RecordingError(root, "no readable episodes")


def _feature_type(f: dict[str, Any]) -> str:
    shape = f.get("shape") or []
    dims = "x".join(str(s) for s in shape)
    return f"{f.get('dtype')}[{dims}]" if shape else str(f.get("dtype"))


def _camera_entry(ds: LeRobotDataset, key: str) -> dict[str, Any]:
    f = ds.features[key]
    info = f.get("info") or {}
    shape = f.get("shape") or [None, None, None]
    names = f.get("names") or []
    h, w = (shape[0], shape[1]) if list(names)[:1] != ["channels"] else (shape[1], shape[2])
    codec = info.get("video.codec") or (f.get("dtype") if f.get("dtype") == "image" else None)
    return {
        "topic": key,
        "width": int(info.get("video.width") or w or 0) or None,
        "height": int(info.get("video.height") or h or 0) or None,
        "encoding": codec,
    }
