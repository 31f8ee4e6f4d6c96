"""Item names are safe, distinct and stable; bad images are failures, not errors."""

from __future__ import annotations

import json

import pytest
from annotate_fixtures import write_scene

from sketchify.annotate import collect_images, safe_name
from sketchify.annotate.items import unique_names


@pytest.mark.parametrize(("text", "name"), [
    ("frame", "frame"), ("my frame (2).final", "my-frame-2-final"), ("../../etc/passwd", "etc-passwd"),
    ("frame_0012", "frame-0012"), ("a_b_7", "a_b-7"), ("..", "image"), ("", "image"),
    ("%2e%2e%2f", "2e-2e-2f"), ("épisode_1", "pisode-1"), ("x" * 200, "x" * 96),
])
def test_safe_names(text, name):
    assert safe_name(text) == name


def test_collisions_take_the_folder_name_then_a_number(tmp_path):
    paths = [tmp_path / "left" / "cam.png", tmp_path / "right" / "cam.png", tmp_path / "right" / "cam.jpg",
             tmp_path / "other.png"]
    assert unique_names(paths) == ["left-cam", "right-cam", "right-cam-2", "other"]


def test_folders_expand_to_images_and_scenario_goals(tmp_path):
    write_scene(tmp_path / "frames" / "b.png")
    write_scene(tmp_path / "frames" / "a.jpg")
    (tmp_path / "frames" / "notes.txt").write_text("not an image")
    for sid in ("move_near-plain-0", "knock_over-plain-1"):  # `sketchify sim scenarios` folders
        write_scene(tmp_path / "frames" / sid / "goal.png")
        (tmp_path / "frames" / sid / "scenario.json").write_text(json.dumps({"id": sid}))
    items, failures = collect_images([tmp_path / "frames"])
    assert not failures
    assert [it.name for it in items] == ["a", "b", "knock_over-plain-1", "move_near-plain-0"]
    assert items[0].media_type == "image/jpeg" and items[1].media_type == "image/png"


def test_unreadable_images_are_failures_and_the_rest_are_kept(tmp_path):
    good = write_scene(tmp_path / "good.png")
    bad = tmp_path / "bad.png"
    bad.write_bytes(good.read_bytes()[:80])  # truncated
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"hello")
    empty = tmp_path / "empty.jpg"
    empty.write_bytes(b"")
    items, failures = collect_images([bad, good, junk, empty, tmp_path / "missing.png"])
    assert [it.name for it in items] == ["good"]
    assert [(f.path, f.reason) for f in failures] == [
        (str(bad), "image bytes do not decode"),
        (str(junk), "cannot be read as an image"),
        (str(empty), "empty file"),
        (str(tmp_path / "missing.png"), "no such file"),
    ]
