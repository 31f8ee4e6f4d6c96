"""Rows -> frames as LeRobot matches them: the frame nearest ``from_timestamp + timestamp``,
within half a frame, whichever end convention ``to_timestamp`` follows; a video a frame or two
short loses its trailing rows, a shorter one fails its episode."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from datasets import (
    Spec,
    actions_of,
    edit_episodes_meta,
    frame_pixels,
    inclusive_ends,
    write_v3,
    write_video,
)

from sketchify.cli import main
from sketchify.episodes.errors import RecordingError
from sketchify.episodes.lerobot import DatasetReader, match_frames, spare_rows
from sketchify.pipeline import Pipeline
from sketchify.shards import open_shards

CONVENTIONS = ("exclusive", "inclusive")


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return 99.0 if mse == 0 else float(10 * np.log10(255.0**2 / mse))


def _read(root: Path) -> list:
    with DatasetReader(root, Pipeline()) as reader:
        return list(reader)


def _own_frames(ep, index: int, spec: Spec) -> bool:
    """Every frame is this episode's frame t (not its neighbour's): the pictures differ by
    more than lossy coding blurs them."""
    return all(psnr(f.rgb(), frame_pixels(index, t, 0, spec.size)) > 30 for t, f in enumerate(ep.frames))


def _dataset(tmp_path: Path, convention: str, spec: Spec) -> Path:
    root = write_v3(tmp_path / "demo", spec)
    if convention == "inclusive":
        inclusive_ends(root, spec)
    return root


@pytest.mark.parametrize("convention", CONVENTIONS)
@pytest.mark.parametrize("codec", ["mpeg4", "h264"])
def test_every_row_gets_its_frame_under_both_end_conventions(tmp_path, convention, codec):
    """Three episodes back to back in one file: each gets all its rows' frames, the last one
    included, and none of the next episode's."""
    spec = Spec(episodes=(6, 5, 7), episodes_per_file=3, cameras=("cam",), codec=codec)
    items = _read(_dataset(tmp_path, convention, spec))
    assert [len(e) for e in items] == [6, 5, 7]
    for i, ep in enumerate(items):
        assert _own_frames(ep, i, spec), f"episode {i}"
        assert np.array_equal(ep.actions, actions_of(i, len(ep), 4))
        assert ep.meta["dropped_no_frame"] == 0


@pytest.mark.parametrize("convention", CONVENTIONS)
def test_the_next_episodes_first_frame_is_not_taken(tmp_path, convention):
    """Episode 0's video lacks its last frame and episode 1's first frame follows where it would
    be: that frame is episode 1's, so episode 0 loses its last row and episode 1 keeps all."""
    spec = Spec(episodes=(6, 5, 7), episodes_per_file=3, cameras=("cam",), codec="mpeg4")
    root = write_v3(tmp_path / "demo", spec)
    short = replace(spec, episodes=(5, 5, 7))  # the video: episode 0 one frame short
    spans = write_video(root / "videos/cam/chunk-000/file-000.mp4", [0, 1, 2], short, 0)
    ends = [b - (1 / spec.fps if convention == "inclusive" else 0) for _, b in spans]

    def edit(row: dict) -> None:
        k = row["episode_index"]
        row["videos/cam/from_timestamp"], row["videos/cam/to_timestamp"] = spans[k][0], ends[k]

    edit_episodes_meta(root, edit)
    items = _read(root)
    assert [len(e) for e in items] == [5, 5, 7]
    assert items[0].meta["dropped_no_frame"] == 1
    for i, ep in enumerate(items):
        assert _own_frames(ep, i, spec), f"episode {i}"


def _short_dataset(tmp_path: Path, length: int, missing: int) -> tuple[Path, Spec]:
    spec = Spec(episodes=(5, length), episodes_per_file=1, cameras=("cam",), codec="mpeg4")
    root = write_v3(tmp_path / "demo", spec)
    write_video(root / "videos/cam/chunk-000/file-001.mp4", [1], replace(spec, episodes=(5, length - missing)), 0)
    return root, spec


def _relabel(root: Path, out: Path) -> int:
    return main(["relabel", str(root), str(out), "--goal-mix", "image=1", "--workers", "1"])


def test_a_video_two_frames_short_drops_two_rows_and_says_so(tmp_path, capsys):
    root, _ = _short_dataset(tmp_path, 30, 2)
    out = tmp_path / "out"
    assert _relabel(root, out) == 0
    said = capsys.readouterr()
    assert "relabelled 2 episodes, 33 steps into 1 shards; 0 failures; 2 rows without a video frame dropped" in said.out
    assert "warning: " in said.err and "episode 1: its last 2 of 30 rows have no video frame" in said.err
    samples = {s.key: s for s in open_shards(out)}
    assert len(samples["demo_000001"]) == 28
    assert np.array_equal(samples["demo_000001"].actions, actions_of(1, 30, 4)[:28])
    assert samples["demo_000001"].meta["episode_meta"]["dropped_no_frame"] == 2
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["shards"][0]["dropped_no_frame"] == 2 and manifest["totals"]["dropped_no_frame"] == 2
    assert (out / "failures.jsonl").read_text() == ""


def test_the_summary_line_counts_the_dropped_rows(tmp_path, capsys):
    root, _ = _short_dataset(tmp_path, 12, 1)
    assert _relabel(root, tmp_path / "out") == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert "relabelled 2 episodes, 16 steps into 1 shards; 0 failures; 1 rows without a video frame dropped" in line


def test_a_one_camera_output_without_dropped_rows_names_none(tmp_path, capsys):
    root, _ = _short_dataset(tmp_path, 12, 0)
    out = tmp_path / "out"
    assert _relabel(root, out) == 0
    assert "dropped" not in capsys.readouterr().out
    manifest = json.loads((out / "manifest.json").read_text())
    assert "dropped_no_frame" not in manifest["shards"][0] and "dropped_no_frame" not in manifest["totals"]


def test_three_frames_short_fails_the_episode_with_the_reason(tmp_path):
    root, _ = _short_dataset(tmp_path, 30, 3)
    out = tmp_path / "out"
    assert _relabel(root, out) == 3
    (failure,) = [json.loads(line) for line in (out / "failures.jsonl").read_text().splitlines()]
    assert failure["episode"] == "demo_000001"
    assert "row 27 of 30" in failure["reason"] and "video shorter than the episode" in failure["reason"]
    assert [s.key for s in open_shards(out)] == ["demo_000000"]


@pytest.mark.parametrize(("missing", "ok"), [(3, True), (4, False)])
def test_one_percent_of_a_long_episode_may_go(tmp_path, missing, ok):
    root, _ = _short_dataset(tmp_path, 300, missing)
    items = _read(root)
    if ok:
        assert len(items[1]) == 297 and items[1].meta["dropped_no_frame"] == 3
    else:
        assert isinstance(items[1], RecordingError) and "video shorter than the episode" in str(items[1])


def test_a_hole_in_the_middle_fails_the_episode(tmp_path):
    """Only trailing rows may go: a missing frame inside the episode is a broken video."""
    spec = Spec(episodes=(5, 12), episodes_per_file=1, cameras=("cam",), codec="mpeg4")
    root = write_v3(tmp_path / "demo", spec)
    write_video(root / "videos/cam/chunk-000/file-001.mp4", [1], spec, 0, skip=frozenset({6}))
    items = _read(root)
    assert len(items[0]) == 5
    assert isinstance(items[1], RecordingError) and "row 6 of 12" in str(items[1])


def test_match_frames_rules():
    frames = [(t / 10, t) for t in range(8)]
    targets = np.arange(10) / 10
    half = 0.05
    assert spare_rows(30) == 2 and spare_rows(300) == 3 and spare_rows(1000) == 10
    assert match_frames(frames, targets, half, Path("v.mp4"), 0, spare=2) == list(range(8))
    with pytest.raises(RecordingError, match=r"row 8 of 10"):
        match_frames(frames, targets, half, Path("v.mp4"), 0, spare=1)
    with pytest.raises(RecordingError, match=r"row 0 of 3"):  # none left: not a short video
        match_frames(frames, np.arange(3) / 10 + 5, half, Path("v.mp4"), 0, spare=3)
