"""LeRobot datasets (v3.0, v2.1) written here with pyarrow and PyAV -> Episodes, failures, inspect."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import jsonschema
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from datasets import Spec, actions_of, frame_pixels, write_v3, write_v21

from sketchify.cli import main
from sketchify.episodes import detect_format, find_recordings, read_recording
from sketchify.episodes.errors import RecordingError
from sketchify.episodes.lerobot import DatasetReader, VideoFrames
from sketchify.episodes.reader import inspect_recording
from sketchify.pipeline import Pipeline, SourceConfig, load_schema

TOP = Pipeline(source=SourceConfig(image_topic="observation.images.top"))
WRIST = Pipeline(source=SourceConfig(image_topic="observation.images.wrist"))
WRITERS = {"v3.0": write_v3, "v2.1": write_v21}


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return 99.0 if mse == 0 else float(10 * np.log10(255.0**2 / mse))


@pytest.fixture(scope="module", params=sorted(WRITERS))
def dataset(request, tmp_path_factory) -> Path:
    return WRITERS[request.param](tmp_path_factory.mktemp("lr") / "demo", Spec())


def _check_episodes(episodes, spec: Spec, camera: int) -> None:
    assert [len(e) for e in episodes] == list(spec.episodes)
    for i, ep in enumerate(episodes):
        assert ep.id == f"demo_{i:06d}"
        assert np.array_equal(ep.actions, actions_of(i, len(ep), len(spec.action_names)))
        assert ep.action_names == spec.action_names
        assert ep.state_names == ("j0", "j1", "j2") and np.all(ep.state[:, 0] == i)
        assert ep.instruction == spec.tasks[i % len(spec.tasks)]
        assert ep.stamps_ns.tolist() == [round(t / spec.fps * 1e6) * 1000 for t in range(len(ep))]
        for t, frame in enumerate(ep.frames):
            assert frame.format == "jpeg"  # encoded once, passed through by relabel
            assert psnr(frame.rgb(), frame_pixels(i, t, camera, spec.size)) > 30


def test_reads_every_episode_of_both_layouts(dataset):
    assert detect_format(dataset) == "lerobot"
    assert find_recordings([dataset.parent]) == [dataset]  # one recording, not its files
    _check_episodes(read_recording(dataset, TOP), Spec(), camera=0)
    _check_episodes(read_recording(dataset, WRIST), Spec(), camera=1)


def test_several_cameras_and_none_chosen_lists_the_keys(dataset):
    with pytest.raises(RecordingError, match=r"several camera keys.*observation.images.top, observation.images.wrist"):
        read_recording(dataset)


@pytest.mark.parametrize("codec", ["mpeg4", "av1"])
def test_other_codecs(tmp_path, codec):
    spec = Spec(codec=codec, cameras=("observation.images.front",), episodes=(4, 6, 5))
    root = write_v3(tmp_path / "demo", spec)
    episodes = read_recording(root)  # a single camera needs no choice
    _check_episodes(episodes, spec, camera=0)


def test_own_feature_names_and_pipeline_field(tmp_path):
    spec = Spec(action_key="actions", cameras=("cam_high",), state=False, episodes=(3, 4))
    root = write_v3(tmp_path / "demo", spec)
    eps = read_recording(root)  # "actions" is the only feature named like an action
    assert [e.actions.shape for e in eps] == [(3, 4), (4, 4)]
    assert eps[0].state is None and eps[0].meta["image_topic"] == "cam_high"
    pipe = Pipeline().replace(actions=replace(Pipeline().actions, field="frame_index"))
    assert read_recording(root, pipe)[1].actions[:, 0].tolist() == [0, 1, 2, 3]


def test_seeks_to_an_episode_instead_of_decoding_from_the_start(tmp_path):
    spec = Spec(episodes=(40, 40, 40), episodes_per_file=3, cameras=("cam",), codec="mpeg4")
    root = write_v3(tmp_path / "demo", spec)
    video = VideoFrames(root / "videos/cam/chunk-000/file-000.mp4")
    decoded = []
    real = video._seek

    def counting_seek(start_s: float) -> None:
        real(start_s)
        inner = video._iter

        def counted():
            for frame in inner:
                decoded.append(frame.time)
                yield frame

        video._iter = counted()

    video._seek = counting_seek
    frames = video.span(80 / 30, 120 / 30, 0.5 / 30, lambda f: f.time)  # the third episode only
    video.close()
    assert len(frames) == 40 and frames[0][1] == pytest.approx(80 / 30)
    assert min(decoded) >= 80 / 30 - 12 / 30  # from the keyframe before it (mpeg4 GOP: 12)


def _relabel(inputs: Path, out: Path, *extra: str) -> int:
    return main(["relabel", str(inputs), str(out), "--goal-mix", "image=1", "--workers", "1", *extra])


def _failures(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "failures.jsonl").read_text().splitlines()]




def test_bad_episodes_are_failures_the_others_are_relabelled(tmp_path):
    spec = Spec(episodes=(5, 6, 4, 7, 5, 6, 3), episodes_per_file=1, cameras=("observation.images.top",))
    root = write_v3(tmp_path / "demo", spec)
    vid = root / "videos/observation.images.top/chunk-000"
    (vid / "file-001.mp4").unlink()  # missing video
    data = (vid / "file-002.mp4").read_bytes()
    (vid / "file-002.mp4").write_bytes(data[: len(data) // 2])  # truncated video
    table = pq.read_table(root / "data/chunk-000/file-003.parquet")
    pq.write_table(table.drop(["action"]), root / "data/chunk-000/file-003.parquet")  # no action column
    meta_path = root / "meta/episodes/chunk-000/file-000.parquet"
    meta = pq.read_table(meta_path).to_pylist()
    meta[4]["videos/observation.images.top/from_timestamp"] += 0.0  # episode 4 stays good
    meta[5]["length"] = 9  # longer than its video and rows: caught
    pq.write_table(pa.Table.from_pylist(meta), meta_path)
    out = tmp_path / "out"
    assert _relabel(root, out) == 3
    failures = {f["episode"]: f["reason"] for f in _failures(out)}
    assert set(failures) == {"demo_000001", "demo_000002", "demo_000003", "demo_000005"}
    assert "videos/observation.images.top/chunk-000/file-001.mp4: episode 1: video missing" in failures["demo_000001"]
    assert "file-002.mp4" in failures["demo_000002"]
    assert "without declared column(s) action" in failures["demo_000003"]
    assert "length 9" in failures["demo_000005"]
    from sketchify.shards import open_shards

    samples = list(open_shards(out))
    assert [s.key for s in samples] == ["demo_000000", "demo_000004", "demo_000006"]
    assert [len(s) for s in samples] == [5, 5, 3]
    assert np.array_equal(samples[1].actions, actions_of(4, 5, 4))


def test_video_shorter_than_its_episode(tmp_path):
    spec = Spec(episodes=(5, 6), episodes_per_file=1, cameras=("cam",), codec="mpeg4")
    root = write_v3(tmp_path / "demo", spec)
    short = replace(spec, episodes=(5, 3))
    from datasets import write_video

    write_video(root / "videos/cam/chunk-000/file-001.mp4", [1], short, 0)  # 3 of 6 frames
    reader = DatasetReader(root, Pipeline())
    items = list(reader)
    reader.close()
    assert len(items[0]) == 5
    assert isinstance(items[1], RecordingError) and "video shorter than the episode" in str(items[1])


def test_paths_outside_the_templates_name_the_expected_path(tmp_path):
    root = write_v21(tmp_path / "demo", Spec(cameras=("cam",)))
    shutil.move(root / "data/chunk-000/episode_000001.parquet", root / "data/chunk-000/ep1.parquet")
    reader = DatasetReader(root, Pipeline())
    items = list(reader)
    assert "data/chunk-000/episode_000001.parquet: no such file (expected from the data_path template)" in str(items[1])
    info = json.loads((root / "meta/info.json").read_text())
    info["data_path"] = "data/{chunk}/{name}.parquet"
    (root / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(RecordingError, match=r"data_path template 'data/\{chunk\}/\{name\}.parquet' uses chunk, name"):
        read_recording(root)


def test_inspect_json_lists_episodes_cameras_features_fps(dataset, capsys):
    assert main(["inspect", str(dataset), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    jsonschema.Draft202012Validator(load_schema("inspect.schema.json")).validate(report)
    (entry,) = report["files"]
    assert entry["format"] == "lerobot" and entry["image"] is None  # two cameras, none chosen
    assert "several camera keys" in entry["warnings"][0]
    lr = entry["lerobot"]
    assert lr["fps"] == 30 and lr["camera_keys"] == ["observation.images.top", "observation.images.wrist"]
    assert lr["features"]["action"] == {"dtype": "float32", "shape": [4]}
    ok = inspect_recording(dataset, TOP)
    assert [e["frames"] for e in ok["episodes"]] == [6, 5, 7]
    assert ok["episodes"][1]["instruction"] == "open the drawer"
    assert {i["topic"]: i["encoding"] for i in ok["images"]}["observation.images.top"] == "h264"
    assert main(["inspect", str(dataset)]) == 0
    text = capsys.readouterr().out
    assert "30 fps, 3 episodes, camera keys: observation.images.top, observation.images.wrist" in text


def test_another_tools_dataset_with_missing_videos(tmp_path):
    """Its own camera key and action feature names, 30 fps, AV1, two episodes per video file,
    one video file missing: each present episode is one sample of ``length`` frames with the
    parquet's actions, each missing one a failures line, exit 3."""
    spec = Spec(episodes=(4, 6, 5, 3, 4), cameras=("observation.images.cam_high",), action_key="actions",
                action_names=("j1", "j2", "j3", "gripper"), codec="av1", episodes_per_file=2)  # fmt: skip
    root = write_v3(tmp_path / "other", spec)
    (root / "videos/observation.images.cam_high/chunk-000/file-001.mp4").unlink()  # episodes 2, 3
    out = tmp_path / "out"
    assert _relabel(root, out) == 3
    assert sorted(f["episode"] for f in _failures(out)) == ["other_000002", "other_000003"]
    from sketchify.shards import open_shards

    samples = {s.key: s for s in open_shards(out)}
    assert sorted(samples) == ["other_000000", "other_000001", "other_000004"]
    table = pq.read_table(root / "data/chunk-000/file-002.parquet").to_pydict()
    assert len(samples["other_000004"]) == 4
    assert np.array_equal(samples["other_000004"].actions, np.array(table["actions"], np.float32))
    assert samples["other_000001"].meta["action_names"] == ["j1", "j2", "j3", "gripper"]


def test_a_stream_that_starts_late_is_read_from_its_first_frame(tmp_path):
    spec = Spec(episodes=(5, 6), cameras=("cam",), codec="mpeg4")
    root = write_v21(tmp_path / "demo", spec)
    from datasets import write_video

    write_video(root / "videos/chunk-000/cam/episode_000001.mp4", [1], spec, 0, first_pts=4)
    episodes = read_recording(root)
    assert [len(e) for e in episodes] == [5, 6]
    assert psnr(episodes[1].frames[0].rgb(), frame_pixels(1, 0, 0, spec.size)) > 30


def test_image_features_in_the_parquet_pass_through(tmp_path):
    """``image`` cameras (PNG bytes in the data parquet, as LeRobot's image datasets store them)."""
    import cv2

    spec = Spec(episodes=(3, 4), cameras=(), episodes_per_file=2)
    root = write_v3(tmp_path / "demo", spec)
    path = root / "data/chunk-000/file-000.parquet"
    table = pq.read_table(path)
    eps, frames = table.column("episode_index").to_pylist(), table.column("frame_index").to_pylist()
    pngs = [cv2.imencode(".png", frame_pixels(e, t, 0, 16)[..., ::-1])[1].tobytes() for e, t in zip(eps, frames, strict=True)]
    cells = pa.array([{"bytes": b, "path": None} for b in pngs], pa.struct([("bytes", pa.binary()), ("path", pa.string())]))
    pq.write_table(table.append_column("observation.image", cells), path)
    info = json.loads((root / "meta/info.json").read_text())
    info["features"]["observation.image"] = {"dtype": "image", "shape": [16, 16, 3], "names": ["height", "width", "channel"]}
    (root / "meta/info.json").write_text(json.dumps(info))
    episodes = read_recording(root)
    assert [len(e) for e in episodes] == [3, 4]
    assert episodes[1].frames[2].format == "png" and episodes[1].frames[2].data == pngs[3 + 2]
    assert np.array_equal(episodes[1].frames[2].rgb(), frame_pixels(1, 2, 0, 16))


def test_a_dataset_larger_than_a_shard_is_cut_and_shared_by_workers(tmp_path):
    """episodes_per_shard 2 cuts a 5-episode dataset into 3 shards (in metadata order, the bad
    episode a failure of its own shard); one and two workers write the same bytes."""
    spec = Spec(episodes=(3, 4, 3, 5, 4), cameras=("cam",), episodes_per_file=2, codec="mpeg4")
    root = write_v3(tmp_path / "demo", spec)
    (root / "videos/cam/chunk-000/file-001.mp4").unlink()  # episodes 2 and 3
    outs = []
    for workers in ("1", "2"):
        out = tmp_path / f"out{workers}"
        assert _relabel(root, out, "--episodes-per-shard", "2", "--workers", workers) == 3
        outs.append(out)
    manifest = json.loads((outs[0] / "manifest.json").read_text())
    assert [s["recordings"] for s in manifest["shards"]] == [[f"{root}[0:2]"], [f"{root}[2:4]"], [f"{root}[4:5]"]]
    assert [s["keys"] for s in manifest["shards"]] == [["demo_000000", "demo_000001"], [], ["demo_000004"]]
    assert sorted(f["episode"] for f in _failures(outs[0])) == ["demo_000002", "demo_000003"]
    for name in ("shard-000000.tar", "shard-000002.tar", "failures.jsonl"):
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes()
