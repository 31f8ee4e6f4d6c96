"""``sketchify inspect``: JSON per docs/design.md (validated against the schema), table, exit codes."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import jsonschema
import pytest
import recordings as R
from recordings import FIXTURES

from sketchify.cli import main
from sketchify.pipeline import load_schema


def _inspect_json(capsys, *args: str) -> tuple[int, dict]:
    rc = main(["inspect", "--json", *args])
    out = capsys.readouterr().out
    report = json.loads(out)
    jsonschema.Draft202012Validator(load_schema("inspect.schema.json")).validate(report)
    return rc, report


IMAGE_TYPE = {
    "mcap_protobuf.mcap": "foxglove.CompressedImage",
    "mcap_protobuf_raw.mcap": "foxglove.RawImage",
    "mcap_json.mcap": "foxglove.CompressedImage",
    "mcap_json_unindexed.mcap": "foxglove.CompressedImage",
}


def test_inspect_json_every_format(recordings_dir, capsys):
    rc, report = _inspect_json(capsys, str(recordings_dir))
    assert rc == 0
    files = {f["path"]: f for f in report["files"]}
    assert sorted(files) == sorted(str(recordings_dir / n) for n in FIXTURES)
    for name, (_w, fmt, kind) in FIXTURES.items():
        entry = files[str(recordings_dir / name)]
        assert entry["error"] is None and entry["format"] == fmt, name
        last = R.log_ns(R.N - 1) + (0 if "json" in name else 1_000_000)  # the last action
        assert entry["duration_s"] == pytest.approx((last - (R.log_ns(0) - 1_000_000)) / 1e9), name
        topics = {t["name"]: t for t in entry["topics"]}
        cam = entry["image"]["topic"]
        assert topics[cam]["count"] == R.N
        assert topics[cam]["type"] == IMAGE_TYPE.get(name, "sensor_msgs/msg/CompressedImage" if kind in ("jpeg", "png") else "sensor_msgs/msg/Image")
        assert entry["image"] == {"topic": cam, "width": R.W, "height": R.H, "encoding": kind.split("+")[0]}
        (ep,) = entry["episodes"]
        assert (ep["frames"], ep["action_dim"], ep["instruction"]) == (R.N, 3, R.INSTRUCTION)
        assert (ep["start_ns"], ep["end_ns"]) == (R.stamp_ns(0), R.stamp_ns(R.N - 1))
        if name.startswith(("ros", "mcap_ros")):
            assert topics[cam.replace("camera/image/compressed", "joint_states").replace("camera/image_raw", "joint_states")]["type"] == "sensor_msgs/msg/JointState"
    slashless = files[str(recordings_dir / "mcap_ros2.mcap")]
    assert {t["name"] for t in slashless["topics"]} == {"instruction", "camera/image/compressed", "action", "joint_states"}


def test_four_good_and_one_truncated(recordings_dir, tmp_path, capsys):
    for name in ("ros1.bag", "ros2_mcap", "mcap_ros2.mcap", "mcap_protobuf.mcap"):
        src = recordings_dir / name
        (shutil.copytree if src.is_dir() else shutil.copy)(src, tmp_path / name)
    blob = (recordings_dir / "mcap_ros1.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(blob[: len(blob) // 2])
    rc, report = _inspect_json(capsys, str(tmp_path))
    assert rc == 1
    errors = {f["path"]: f["error"] for f in report["files"]}
    assert len(errors) == 5
    assert [p for p, e in errors.items() if e] == [str(tmp_path / "cut.mcap")]
    assert all(f["episodes"] for f in report["files"] if not f["error"])
    rc = main(["inspect", str(tmp_path)])
    captured = capsys.readouterr()
    assert rc == 1 and "truncated MCAP" in captured.err and "ros2_mcap" in captured.out


def test_random_bytes_no_traceback(tmp_path):
    bad = tmp_path / "noise.mcap"
    bad.write_bytes(bytes((i * 7919) % 251 for i in range(4000)))
    proc = subprocess.run([sys.executable, "-m", "sketchify", "inspect", str(bad)], capture_output=True, text=True)
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr
    assert f"{bad}: unknown format" in proc.stderr
    assert len([line for line in proc.stderr.splitlines() if "error" in line]) == 1


def test_no_action_topic_is_a_warning_unless_strict(tmp_path, capsys):
    msgs = [m for m in R.scenario("jpeg") if m[0] != "/action"]
    path = R.write_ros1(tmp_path / "camera_only.bag", msgs)
    rc, report = _inspect_json(capsys, str(path))
    (entry,) = report["files"]
    assert rc == 0 and entry["error"] is None and entry["episodes"] == []
    assert "no action topic" in entry["warnings"][0]
    assert entry["image"]["width"] == R.W and len(entry["topics"]) == 3
    rc, report = _inspect_json(capsys, "--strict", str(path))
    assert rc == 1 and "no action topic" in report["files"][0]["error"]


def test_pipeline_option_and_missing_path(recordings_dir, tmp_path, capsys):
    pipe = tmp_path / "p.toml"
    pipe.write_text('[source]\nimage_topic = "/cam/rgb8"\n[actions]\ntopic = "/joint_states"\n')
    rc, report = _inspect_json(capsys, "--pipeline", str(pipe), str(recordings_dir / "ros1.bag"), str(tmp_path / "nope"))
    assert rc == 1
    first, missing = report["files"]
    assert "image topic /cam/rgb8 not in recording" in first["warnings"][0]
    assert "no such file" in missing["error"]
    (tmp_path / "empty").mkdir()
    rc, report = _inspect_json(capsys, str(tmp_path / "empty"))
    assert rc == 1 and "no recordings" in report["files"][0]["error"]
