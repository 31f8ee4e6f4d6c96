"""Several cameras from bags and MCAP (``[source] image_topics``): every listed camera's frames,
each aligned to the goal camera's; and the pipeline keys that choose them."""

from __future__ import annotations

import numpy as np
import pytest
from recordings import PERIOD, encode, log_ns, rgb, scenario, stamp_ns, write_mcap_ros2, write_ros1

from sketchify.episodes import read_recording
from sketchify.episodes.errors import RecordingError
from sketchify.errors import ConfigError
from sketchify.pipeline import Pipeline, pipeline_from_dict

WRIST = "/wrist/image/compressed"
FRONT = "/camera/image/compressed"


def wrist_rgb(i: int) -> np.ndarray:
    return rgb(i + 40)[:, ::-1].copy()  # another picture than the front camera's frame i


def two_cameras(skip: frozenset[int] = frozenset(), lag_ns: int = 5_000_000) -> list:
    """The common scenario plus a wrist camera ``lag_ns`` behind the front one, its frames
    ``skip`` left out."""
    msgs = scenario()
    for i in range(6):
        if i in skip:
            continue
        fields = {"header": {"stamp": {"sec": (stamp_ns(i) + lag_ns) // 10**9, "nanosec": (stamp_ns(i) + lag_ns) % 10**9},
                             "frame_id": "wrist"}, "format": "jpeg", "data": encode(wrist_rgb(i), ".jpg")}  # fmt: skip
        msgs.append((WRIST, "sensor_msgs/msg/CompressedImage", log_ns(i) + lag_ns, fields))
    return sorted(msgs, key=lambda m: m[2])


def _pipeline(**source) -> Pipeline:
    return pipeline_from_dict({"source": source, "actions": {"max_skew_ms": 20}})


CANDIDATES = {("front", i): rgb(i) for i in range(6)} | {("wrist", i): wrist_rgb(i) for i in range(6)}


def _close(a: np.ndarray, b: np.ndarray) -> bool:
    """``a`` (a decoded 8x12 JPEG) is nearer ``b`` than any other picture of either camera."""
    def err(x: np.ndarray) -> float:
        return float(np.abs(a.astype(int) - x.astype(int)).mean())

    return err(b) == min(err(x) for x in CANDIDATES.values())


@pytest.mark.parametrize("writer", [write_ros1, write_mcap_ros2], ids=["ros1", "mcap"])
def test_two_cameras_each_with_its_own_frames(tmp_path, writer):
    path = writer(tmp_path / ("rec.bag" if writer is write_ros1 else "rec.mcap"), two_cameras())
    (ep,) = read_recording(path, _pipeline(image_topics=[FRONT, WRIST]))
    assert ep.cameras == ("camera_image_compressed", "wrist_image_compressed")
    assert ep.goal_camera == "camera_image_compressed" and ep.frames is ep.views["camera_image_compressed"]
    assert len(ep) == 6
    for i in range(6):
        assert _close(ep.views["camera_image_compressed"][i].rgb(), CANDIDATES["front", i])
        assert _close(ep.views["wrist_image_compressed"][i].rgb(), CANDIDATES["wrist", i])
    assert ep.meta["camera_topics"] == {"camera_image_compressed": FRONT, "wrist_image_compressed": WRIST}
    assert ep.meta["dropped_no_camera"] == 0


def test_the_goal_camera_sets_the_stamps_and_the_goal(tmp_path):
    path = write_ros1(tmp_path / "rec.bag", two_cameras())
    (ep,) = read_recording(path, _pipeline(image_topics=[FRONT, WRIST], goal_camera="wrist_image_compressed"))
    assert ep.goal_camera == "wrist_image_compressed"
    assert all(_close(f.rgb(), CANDIDATES["wrist", i]) for i, f in enumerate(ep.frames))
    assert ep.stamps_ns.tolist() == [stamp_ns(i) + 5_000_000 for i in range(6)]  # the wrist's own


def test_a_frame_without_the_other_cameras_is_dropped(tmp_path):
    """No wrist frame within max_skew_ms (20 ms) of front frame 3: that step goes, as one
    without an action would, and is counted."""
    path = write_ros1(tmp_path / "rec.bag", two_cameras(skip=frozenset({3})))
    (ep,) = read_recording(path, _pipeline(image_topics=[FRONT, WRIST]))
    assert len(ep) == 5 and ep.meta["dropped_no_camera"] == 1 and ep.meta["dropped_frames"] == 1
    assert ep.stamps_ns.tolist() == [stamp_ns(i) for i in (0, 1, 2, 4, 5)]
    assert _close(ep.views["wrist_image_compressed"][3].rgb(), CANDIDATES["wrist", 4])
    assert PERIOD > 20_000_000  # the neighbours are further than the skew allows


def test_a_listed_camera_the_recording_lacks_names_the_image_topics(tmp_path):
    path = write_ros1(tmp_path / "rec.bag", scenario())
    with pytest.raises(RecordingError, match=r"image topic /wrist/image/compressed of source.image_topics not in recording \(image topics: /camera/image/compressed\)"):
        read_recording(path, _pipeline(image_topics=[FRONT, WRIST]))


def test_one_listed_camera_is_one_camera(tmp_path):
    path = write_ros1(tmp_path / "rec.bag", two_cameras())
    (ep,) = read_recording(path, _pipeline(image_topics=[WRIST]))
    assert ep.views == {} and ep.meta["image_topic"] == WRIST


@pytest.mark.parametrize(
    ("source", "message"),
    [
        ({"image_topics": ["/a/image", "a.image"]}, r"/a/image and a.image both make camera name 'a_image'"),
        ({"image_topics": ["/a", "/b"], "goal_camera": "/c"}, r"source.goal_camera = '/c': not one of source.image_topics"),
        ({"image_topics": ["/a", "/b"], "image_topic": "/a"}, r"give either image_topic or image_topics"),
        ({"goal_camera": "a"}, r"source.goal_camera = 'a': needs source.image_topics"),
        ({"image_topics": []}, r"image_topics"),
    ],
)
def test_camera_keys_are_checked_at_the_edge(source, message):
    with pytest.raises(ConfigError, match=message):
        pipeline_from_dict({"source": source})


def test_a_one_camera_pipeline_echoes_as_before():
    assert "image_topics" not in Pipeline().to_dict()["source"]
    p = pipeline_from_dict({"source": {"image_topics": ["observation.images.top", "/wrist/image_raw"], "goal_camera": "wrist_image_raw"}})
    assert p.to_dict()["source"]["image_topics"] == ["observation.images.top", "/wrist/image_raw"]
    assert p.cameras == ("observation.images.top", "/wrist/image_raw") and p.goal_topic == "/wrist/image_raw"


def test_relabel_writes_both_cameras_of_a_bag(tmp_path):
    from sketchify.cli import main
    from sketchify.shards import open_shards, read_manifest

    (tmp_path / "in").mkdir()
    write_ros1(tmp_path / "in" / "rec.bag", two_cameras())
    toml = tmp_path / "p.toml"
    toml.write_text(f'[source]\nimage_topics = ["{FRONT}", "{WRIST}"]\ngoal_camera = "{WRIST}"\n[actions]\nmax_skew_ms = 20\n')
    out = tmp_path / "out"
    assert main(["relabel", str(tmp_path / "in"), str(out), "--goal-mix", "image=1", "--workers", "1", "--pipeline", str(toml)]) == 0
    (sample,) = open_shards(out)
    assert sample.cameras == ("camera_image_compressed", "wrist_image_compressed") and len(sample) == 6
    assert sample.goal_camera == "wrist_image_compressed" and sample.goal == sample.views["wrist_image_compressed"][-1][1]
    assert [c["topic"] for c in sample.meta["cameras"]] == [FRONT, WRIST]
    assert read_manifest(out)["goal_camera"] == "wrist_image_compressed"
