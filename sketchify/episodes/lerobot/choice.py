"""Choosing a dataset's camera key(s), action feature and state feature from the pipeline."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sketchify.episodes.errors import RecordingError
from sketchify.episodes.lerobot.errors import LeRobotTopicError
from sketchify.episodes.lerobot.metadata import CAMERA_DTYPES, STATE_FEATURE, LeRobotDataset
from sketchify.pipeline import Pipeline


@dataclass(frozen=True)
class Choice:
    camera: str | None
    camera_error: LeRobotTopicError | None
    action: str | None
    action_error: LeRobotTopicError | None
    state: str | None
    cameras: tuple[str, ...] = ()  # several cameras (``source.image_topics``); ``camera`` makes the goal


def choose(ds: LeRobotDataset, pipeline: Pipeline) -> Choice:
    """The camera key(s) (``source.image_topic`` / ``image_topics``) and action feature
    (``actions.field``)."""
    cameras = pipeline.cameras
    cam, cam_err = _choose_camera(ds, pipeline.goal_topic)
    missing = [k for k in cameras if k not in ds.cameras]
    if missing:
        cam, cam_err = None, LeRobotTopicError(
            ds.root, f"camera key {missing[0]} of source.image_topics not in dataset (camera keys: {_list(ds.cameras)})"
        )
    act, act_err = _choose_action(ds, pipeline.actions.field or pipeline.actions.topic)
    state = pipeline.actions.state_topic or (STATE_FEATURE if STATE_FEATURE in ds.features else None)
    if state is not None and state not in ds.features:
        raise RecordingError(ds.root, f"actions.state_topic {state} is not a feature ({_list(ds.features)})")
    return Choice(cam, cam_err, act, act_err, state, cameras)


def _list(items: Any) -> str:
    return ", ".join(sorted(items)) or "none"


def _choose_camera(ds: LeRobotDataset, want: str | None) -> tuple[str | None, LeRobotTopicError | None]:
    if want is not None:
        if want in ds.cameras:
            return want, None
        return None, LeRobotTopicError(ds.root, f"camera key {want} not in dataset (camera keys: {_list(ds.cameras)})")
    if len(ds.cameras) == 1:
        return ds.cameras[0], None
    ours = ((ds.info.get("sketchify") or {}).get("export") or {}).get("camera_key")
    if ours in ds.cameras:  # our export: the observation camera, not the goal keys beside it
        return ours, None
    if not ds.cameras:
        return None, LeRobotTopicError(ds.root, f"no camera key (features: {_list(ds.features)})")
    return None, LeRobotTopicError(
        ds.root, f"several camera keys, set source.image_topic to one of: {_list(ds.cameras)}"
    )


def _choose_action(ds: LeRobotDataset, want: str | None) -> tuple[str | None, LeRobotTopicError | None]:
    numeric = [k for k, f in ds.features.items() if f.get("dtype") not in (*CAMERA_DTYPES, "string")]
    if want is not None:
        if want in numeric:
            return want, None
        return None, LeRobotTopicError(ds.root, f"action feature {want} not in dataset (features: {_list(numeric)})")
    if "action" in numeric:
        return "action", None
    found = [k for k in numeric if "action" in k.lower()]
    if len(found) == 1:
        return found[0], None
    if not found:
        return None, LeRobotTopicError(
            ds.root, f"no action feature (none named like 'action'): set actions.field to one of: {_list(numeric)}"
        )
    return None, LeRobotTopicError(ds.root, f"several features named like 'action', set actions.field to one of: {_list(found)}")


def feature_names(ds: LeRobotDataset, key: str, dim: int, prefix: str) -> tuple[str, ...]:
    """``names`` of a feature: a list, or LeRobot's older ``{"motors": [...]}`` form."""
    names = ds.features[key].get("names")
    if isinstance(names, dict):
        names = next((v for v in names.values() if isinstance(v, list)), None)
    if isinstance(names, list) and len(names) == dim and all(isinstance(n, str) for n in names):
        return tuple(names)
    return tuple(f"{prefix}{i}" for i in range(dim))
