"""sketchify relabel: deterministic, resumable, nothing lost, nothing doubled."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from procs import BlockedBag, cmdline, descendants, holding, kill_all, pool_workers
from relabel_fixtures import ACTION_NAMES, action_rows, write_recording

from sketchify.cli import main
from sketchify.episodes import read_recording
from sketchify.pipeline import Pipeline
from sketchify.relabel import (
    RecordingPlan,
    RelabelConfig,
    RelabelError,
    find_inputs,
    parse_mix,
    plan_shards,
    relabel,
)
from sketchify.relabel.shard_writer import part_name
from sketchify.shards import ShardError, open_shards, read_manifest, sha256_file

REPO = Path(__file__).resolve().parents[2]


def _files(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(out.iterdir())}


def _run(inputs, out, translator, **kw) -> int:
    return _summary(inputs, out, translator, **kw).exit_code


def _summary(inputs, out, translator, **kw):
    kw.setdefault("episodes_per_shard", 2)
    kw.setdefault("workers", 1)
    config = RelabelConfig(
        inputs=tuple(str(i) for i in inputs),
        out=str(out),
        translator=str(translator),
        progress=False,
        **kw,
    )
    return relabel(config)


def _cli(*args: str, **kw) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-m", "sketchify", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=REPO,
        **kw,
    )


def _validator(name: str):
    import jsonschema

    return jsonschema.Draft202012Validator(
        json.loads((REPO / "sketchify/schemas" / name).read_text())
    )


# ---------------------------------------------------------------------------------------------
# Planning


def test_plan_packs_recordings_in_order():
    recs = [RecordingPlan(f"r{i}", f"r{i}", f"r{i}") for i in range(6)]
    shards = plan_shards(recs, [1, 3, 1, 0, 5, 1], per_shard=3)
    assert [[r.path for r in s.recordings] for s in shards] == [
        ["r0"],
        ["r1"],
        ["r2", "r3"],
        ["r4"],
        ["r5"],
    ]
    assert [s.name for s in shards] == [f"shard-{i:06d}.tar" for i in range(5)]
    assert [s.episodes for s in plan_shards(recs, [1] * 6, per_shard=4)] == [4, 2]


def test_keys_are_paths_inside_their_input(tmp_path):
    for rel in ("a/run.mcap", "b/run.mcap", "x.mcap"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_bytes(b"")
    plans = find_inputs([str(tmp_path)])
    assert [p.prefix for p in plans] == ["a_run", "b_run", "x"]
    assert plans[2].prefix == plans[2].natural
    # Given one by one, both would be "run": refused, never renamed.
    with pytest.raises(RelabelError, match=r"run\.mcap: its sample keys \('run'\) are \S+run\.mcap's too"):
        find_inputs([str(tmp_path / "a/run.mcap"), str(tmp_path / "b/run.mcap")])


def test_parse_mix():
    assert parse_mix("line=0.5, image=0.5") == {"line": 0.5, "image": 0.5}
    with pytest.raises(RelabelError, match="not a number"):
        parse_mix("line=lots")


def test_split_recordings_are_planned_by_episode_count(tmp_path, tiny_translator):
    from sketchify.pipeline import EpisodesConfig

    inp = tmp_path / "IN"
    inp.mkdir()
    write_recording(inp, "a", "mcap", seed=1, n=6, gap_after=2)  # two episodes
    write_recording(inp, "b", "ros1", seed=2, n=3)
    write_recording(inp, "c", "mcap", seed=3, n=3)
    pipeline = Pipeline().replace(episodes=EpisodesConfig(split="gap", gap_s=2.0))
    out = tmp_path / "out"
    assert _run([inp], out, tiny_translator, pipeline=pipeline, episodes_per_shard=2) == 0
    shards = read_manifest(out)["shards"]
    assert [(e["keys"], e["steps"]) for e in shards] == [(["a_000", "a_001"], 6), (["b", "c"], 6)]


def test_stem_like_a_split_episode_id_is_refused_when_split(tmp_path, tiny_translator):
    from sketchify.pipeline import EpisodesConfig

    inp = tmp_path / "IN"
    inp.mkdir()
    write_recording(inp, "x", "mcap", seed=1, n=6, gap_after=2)  # x_000, x_001
    write_recording(inp, "x_000", "mcap", seed=2, n=3)
    pipeline = Pipeline().replace(episodes=EpisodesConfig(split="gap", gap_s=2.0))
    with pytest.raises(RelabelError, match=r"x_000\.mcap: its sample keys .* of \S*x\.mcap's episodes"):
        _run([inp], tmp_path / "out", tiny_translator, pipeline=pipeline)
    # One episode per file: no clash.
    assert _run([inp], tmp_path / "out", tiny_translator) == 0
    assert [s.key for s in open_shards(tmp_path / "out")] == ["x", "x_000"]


def test_adding_a_recording_changes_no_other_key(tmp_path, tiny_translator):
    """Keys (and so A's draws) of a recording depend on it alone: a recording added later, even
    one with the same stem elsewhere, renames nothing."""
    inp = tmp_path / "IN"
    inp.mkdir()
    write_recording(inp, "run", "mcap", seed=1, n=3)
    write_recording(inp, "other", "mcap", seed=2, n=3)
    before = {s.key: s.meta for s in _samples(inp, tmp_path / "one", tiny_translator)}
    (inp / "sub").mkdir()
    write_recording(inp / "sub", "run", "mcap", seed=3, n=3)
    write_recording(inp, "aaa", "mcap", seed=4, n=3)
    after = {s.key: s.meta for s in _samples(inp, tmp_path / "two", tiny_translator)}
    assert sorted(after) == ["aaa", "other", "run", "sub_run"]
    for key, meta in before.items():
        assert after[key]["goal"] == meta["goal"]  # the same kind and the same draws


def _samples(inp, out, translator):
    assert _run([inp], out, translator) == 0
    return list(open_shards(out))


def test_same_stem_twice_end_to_end(tmp_path, tiny_translator):
    inp = tmp_path / "IN"
    for sub, seed in (("left", 1), ("right", 2)):
        (inp / sub).mkdir(parents=True)
        write_recording(inp / sub, "run", "mcap", seed=seed, n=3)
    out = tmp_path / "out"
    assert _run([inp], out, tiny_translator) == 0
    samples = list(open_shards(out))
    assert [s.key for s in samples] == ["left_run", "right_run"]
    assert [s.meta["episode_id"] for s in samples] == ["run", "run"]
    assert np.array_equal(samples[1].actions, action_rows(2, 3))


# ---------------------------------------------------------------------------------------------
# The Must-show properties


def test_workers_1_and_2_identical_and_webdataset_reads_exact(
    six_recordings, tmp_path, tiny_translator
):
    one, two = tmp_path / "one", tmp_path / "two"
    assert _run([six_recordings], one, tiny_translator, workers=1) == 0
    pooled = _summary([six_recordings], two, tiny_translator, workers=2)
    assert pooled.exit_code == 0
    assert _files(one) == _files(two)
    # The pool is capped by the core count: on one core this compares two one-worker runs. On
    # two, the parts went to pool processes, not this one; which of them took how many is
    # theirs to race for (the first one up may take all three under load).
    from sketchify.relabel.config import usable_cores

    assert 1 <= len(pooled.workers) <= min(2, usable_cores()), pooled.workers
    assert (os.getpid() in {pid for _, pid in pooled.workers}) == (usable_cores() < 2), pooled.workers
    assert sorted(_files(one)) == ["failures.jsonl", "manifest.json"] + [
        f"shard-00000{i}.tar" for i in range(3)
    ]

    manifest = read_manifest(one)
    assert manifest["complete"] and manifest["totals"] == {
        "episodes": 6,
        "steps": 30,
        "failures": 0,
    }
    for entry in manifest["shards"]:
        assert sha256_file(one / entry["name"]) == entry["sha256"]
        assert (one / entry["name"]).stat().st_size == entry["bytes"]

    # Every frame byte for byte and the actions exactly as recorded, through the webdataset package.
    import webdataset as wds

    recorded = {}
    for entry in manifest["inputs"]:
        (episode,) = read_recording(Path(entry["path"]), Pipeline())
        recorded[episode.id] = episode
    urls = [str(one / e["name"]) for e in manifest["shards"]]
    samples = list(wds.WebDataset(urls, shardshuffle=False).decode())
    keys = ["ep0", "ep1", "ep2", "ep3", "more_ep4", "more_ep5"]  # paths inside IN
    assert sorted(s["__key__"] for s in samples) == keys
    meta_schema = _validator("shard-sample.schema.json")
    kinds = set()
    for s in samples:
        meta = s["meta.json"]
        ep = recorded[meta["episode_id"]]
        meta_schema.validate(meta)
        kinds.add(meta["goal"]["kind"])
        assert meta["frames"] == 5 and meta["action_names"] == list(ACTION_NAMES)
        assert s["actions.npy"].dtype == np.float32 and np.array_equal(s["actions.npy"], ep.actions)
        seed = int(s["__key__"].rsplit("ep", 1)[1])
        assert np.array_equal(s["actions.npy"], action_rows(seed, 5))
        assert np.array_equal(s["timestamps.npy"], ep.stamps_ns)
        assert [s[f"obs.{i:04d}.jpg"] for i in range(5)] == [f.data for f in ep.frames]
        assert s["goal.jpg"] == ep.frames[-1].data and meta["goal"]["copied"]
        assert s["sketch.png"][:8] == b"\x89PNG\r\n\x1a\n"
        assert meta["translator_sha256"] == sha256_file(tiny_translator)
    assert len(kinds) >= 2  # the mix is drawn per episode
    _validator("manifest.schema.json").validate(manifest)


@pytest.mark.slow
def test_kill_9_then_resume_is_byte_identical(six_recordings, tmp_path, tiny_translator):
    write_recording(six_recordings, "a-long", "ros2", seed=1, n=4)
    clean, killed = tmp_path / "clean", tmp_path / "killed"
    assert _run([six_recordings], clean, tiny_translator, episodes_per_shard=1) == 0
    # a-long's worker waits on it until the kill: the kill lands inside the run however fast
    # the other parts go (a long bag, read while the test watched, was sometimes done first)
    blocked = BlockedBag(six_recordings / "a-long", tmp_path / "kept")
    args = ["relabel", str(six_recordings), str(killed), "--translator", str(tiny_translator),
            "--episodes-per-shard", "1", "--workers", "2", "--no-progress"]  # fmt: skip
    proc = subprocess.Popen(
        [sys.executable, "-m", "sketchify", *args], cwd=REPO, env={**os.environ, "OMP_NUM_THREADS": "1"},
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        manifest = killed / "manifest.json"
        # Any shard done (the main process reads parts from the plan's end, so shard 0 may be last).
        if manifest.exists() and '"shard-00000' in manifest.read_text():
            break
        time.sleep(0.02)
    family = descendants(proc.pid)  # the forkserver, its workers, the resource tracker
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    # the workers end with the main process (their parent is the forkserver: a pidfd watch),
    # and the forkserver with them: nothing is left writing into OUT, or holding memory
    deadline = time.monotonic() + 10
    while (left := [p for p in family if _alive(p)]) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not left, [cmdline(p)[:80] for p in left]
    listed = [e["name"] for e in read_manifest(killed)["shards"]]
    assert 1 <= len(listed) < 7, "kill landed outside the run; the test proved nothing"
    blocked.unblock()  # the same bytes and mtime as the clean run read
    # Resumed with one worker: the bytes depend on neither the kill nor the worker count.
    result = _cli(*[a if a != "2" else "1" for a in args], "--resume")
    assert result.returncode == 0, result.stderr
    assert _files(killed) == _files(clean)


def test_resume_redoes_damaged_and_missing_shards_and_clears_temps(
    six_recordings, tmp_path, tiny_translator
):
    out = tmp_path / "out"
    assert _run([six_recordings], out, tiny_translator) == 0
    before = _files(out)
    (out / "shard-000001.tar").write_bytes(before["shard-000001.tar"][:-10240])  # damaged
    (out / "shard-000002.tar").unlink()  # missing
    (out / "shard-000000.tar.tmp").write_bytes(b"half")  # a kill -9 leftover
    (out / "manifest.json.tmp").write_bytes(b"{")
    with pytest.raises(RelabelError, match="--resume"):
        _run([six_recordings], out, tiny_translator)
    assert _run([six_recordings], out, tiny_translator, resume=True) == 0
    assert _files(out) == before


def test_resume_with_another_config_is_refused(six_recordings, tmp_path, tiny_translator):
    out = tmp_path / "out"
    assert _run([six_recordings], out, tiny_translator) == 0
    with pytest.raises(RelabelError, match=r"different config.*seed"):
        _run([six_recordings], out, tiny_translator, resume=True, seed=1)
    assert _run([six_recordings], out, tiny_translator, overwrite=True, seed=1) == 0
    assert read_manifest(out)["seed"] == 1


def test_one_truncated_recording_among_six(six_recordings, tmp_path, tiny_translator):
    bad = six_recordings / "ep0.mcap"
    data = bad.read_bytes()
    bad.write_bytes(data[: len(data) // 2])
    out = tmp_path / "out"
    assert _run([six_recordings], out, tiny_translator) == 3
    lines = (out / "failures.jsonl").read_text().splitlines()
    assert len(lines) == 1
    failure = json.loads(lines[0])
    assert failure["path"] == str(bad) and failure["episode"] is None and failure["reason"]
    assert sorted(s.key for s in open_shards(out)) == ["ep1", "ep2", "ep3", "more_ep4", "more_ep5"]
    manifest = read_manifest(out)
    assert manifest["totals"]["failures"] == 1 and manifest["shards"][0]["failures"] == [failure]


def test_cli_exit_codes_and_foreign_files(six_recordings, tmp_path, tiny_translator):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    result = _cli(
        "relabel",
        str(six_recordings),
        str(out),
        "--translator",
        str(tiny_translator),
        "--workers",
        "1",
    )
    assert result.returncode == 1
    assert (
        result.stderr.count("\n") == 1
        and "notes.txt" in result.stderr
        and "--overwrite" in result.stderr
    )
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    assert main(["relabel", str(out)]) == 2  # no input
    assert main(["relabel", str(six_recordings), str(tmp_path / "o2"), "--goal-mix", "line=x"]) == 2


def test_write_error_names_the_shard_and_leaves_no_half_shard(
    six_recordings, tmp_path, tiny_translator, monkeypatch
):
    from sketchify.relabel import shard_writer

    calls = {"n": 0}
    real = shard_writer._member

    def disk_fills(name, data):
        calls["n"] += 1
        if calls["n"] > 40:
            raise OSError(28, "No space left on device")
        return real(name, data)

    monkeypatch.setattr(shard_writer, "_member", disk_fills)
    out = tmp_path / "out"
    with pytest.raises(
        ShardError, match=r"shard-00000\d\.tar: cannot write shard: .*No space left"
    ):
        _run([six_recordings], out, tiny_translator)
    names = sorted(p.name for p in out.iterdir())
    assert not [n for n in names if n.endswith(".tmp")]
    listed = {e["name"] for e in read_manifest(out)["shards"]}
    assert {n for n in names if n.startswith("shard-")} == listed  # only complete shards
    monkeypatch.undo()
    assert _run([six_recordings], out, tiny_translator, resume=True) == 0
    assert len(list(open_shards(out))) == 6


@pytest.mark.slow
def test_ctrl_c_stops_cleanly(tmp_path, tiny_translator):
    inp = tmp_path / "IN"
    inp.mkdir()
    for i in range(24):
        write_recording(inp, f"ep{i:02d}", "mcap", seed=i, n=4)
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "sketchify", "relabel", str(inp), str(out), "--translator", str(tiny_translator),
         "--episodes-per-shard", "1", "--workers", "2", "--no-progress"],
        cwd=REPO, env={**os.environ, "OMP_NUM_THREADS": "1"}, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # not inherited ignored
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if out.is_dir() and any(p.suffix == ".tar" for p in out.iterdir()):  # the first shard done
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")]


def _relabel_until(args: list[str], ready) -> subprocess.Popen:
    """``sketchify relabel args``, once ``ready(proc)`` is true (or the run ended, or 120 s)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "sketchify", *args], cwd=REPO, env={**os.environ, "OMP_NUM_THREADS": "1"},
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None and not ready(proc):
        time.sleep(0.01)
    return proc


def _blocked_first_part(inp: Path, tmp_path: Path) -> tuple[BlockedBag, str]:
    """``inp/a-long``, the plan's first recording (shard 0), a ROS 2 bag whose worker waits on it
    (a directory is never read ahead by the main process: a worker reads it); the glob of its
    part's attempt files (a part is written under an attempt name, renamed once whole)."""
    write_recording(inp, "a-long", "ros2", seed=1, n=4)
    return BlockedBag(inp / "a-long", tmp_path / "kept"), part_name("shard-000000.tar", 0).removesuffix(".tmp") + ".*.tmp"


def _writers(proc: subprocess.Popen, out: Path, pattern: str) -> list[int]:
    """The pool workers of ``proc`` that hold an attempt file matching ``pattern`` open."""
    workers = pool_workers(proc.pid)
    return [pid for path in sorted(out.glob(pattern)) for pid in holding(workers, path)]


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_a_worker_killed_mid_run_stops_the_job_instead_of_hanging(tmp_path, tiny_translator):
    inp = tmp_path / "IN"
    inp.mkdir()
    blocked, first_part = _blocked_first_part(inp, tmp_path)
    episodes = 7
    for i in range(episodes - 1):
        write_recording(inp, f"ep{i:02d}", "mcap", seed=i, n=4)
    out = tmp_path / "out"
    args = ["relabel", str(inp), str(out), "--translator", str(tiny_translator),
            "--episodes-per-shard", "1", "--workers", "2", "--no-progress"]  # fmt: skip
    # the worker writing the blocked part is killed: its part is lost, and the job must say so
    proc = _relabel_until(args, lambda p: bool(_writers(p, out, first_part)))
    try:
        writing = _writers(proc, out, first_part)
        assert writing and proc.poll() is None
        os.kill(writing[0], signal.SIGKILL)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()  # a hung job must not outlive the test
        kill_all(pool_workers(proc.pid))
    assert proc.returncode == 1 and "died" in err and "--resume" in err, err
    assert not (out / "shard-000000.tar").exists()
    assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")]
    blocked.unblock()
    assert _cli(*[a if a != "2" else "1" for a in args], "--resume").returncode == 0
    assert len(list(open_shards(out))) == episodes


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_killing_an_idle_worker_stops_the_job_instead_of_hanging(tmp_path, tiny_translator):
    """An idle pool worker waits for its next part holding the task queue's lock; killed there,
    it must not take the lock to its grave (multiprocessing.Pool's terminate() then hung)."""
    inp = tmp_path / "IN"
    inp.mkdir()
    blocked, first_part = _blocked_first_part(inp, tmp_path)  # keeps one worker busy
    write_recording(inp, "b-short", "mcap", seed=0, n=4)
    out = tmp_path / "out"
    args = ["relabel", str(inp), str(out), "--translator", str(tiny_translator),
            "--episodes-per-shard", "1", "--workers", "2", "--no-progress"]  # fmt: skip
    # once the short part is done, the other worker is idle
    proc = _relabel_until(args, lambda p: bool(_writers(p, out, first_part)) and (out / "shard-000001.tar").exists())
    try:
        workers = pool_workers(proc.pid)
        assert len(workers) == 2 and proc.poll() is None and _writers(proc, out, first_part)
        kill_all(workers)  # the idle one and the busy (waiting) one
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()  # a hung job must not outlive the test
        kill_all(pool_workers(proc.pid))
    assert proc.returncode == 1 and "died" in err and "--resume" in err, err
    assert not (out / "shard-000000.tar").exists()
    blocked.unblock()
    assert _cli(*[a if a != "2" else "1" for a in args], "--resume").returncode == 0
    assert len(list(open_shards(out))) == 2


def test_examples_relabel(tmp_path, tiny_translator):
    """examples/bags relabels (with the bundled translator when it is there, else a tiny one)."""
    bags = REPO / "examples" / "bags"
    default = REPO / "sketchify" / "translate" / "weights" / "default.safetensors"
    args = ["relabel", str(bags), str(tmp_path / "out"), "--no-progress"]
    if not default.exists():
        args += ["--translator", str(tiny_translator)]
    result = _cli(*args)
    assert result.returncode == 0, result.stderr
    assert "relabelled 8 episodes" in result.stdout  # 4 synthetic pushes + 4 simulator skills
    samples = list(open_shards(tmp_path / "out"))
    assert len(samples) == 8
    assert all(s.actions.shape[1] == 11 and s.meta["instruction"] for s in samples)


def test_third_party_two_camera_protobuf_mcap(tmp_path, tiny_translator):
    """Protobuf cameras (two: the pipeline picks one), actions in a custom CDR message's array."""
    from relabel_fixtures import write_two_camera_protobuf_mcap

    from sketchify.pipeline import ActionsConfig, SourceConfig

    rec = tmp_path / "arm_demo.mcap"
    written = write_two_camera_protobuf_mcap(rec)
    pipeline = Pipeline().replace(
        source=SourceConfig(image_topic="/right/image"),
        actions=ActionsConfig(topic="/arm/command", field="joint_deltas"),
    )
    out = tmp_path / "out"
    assert _run([rec], out, tiny_translator, pipeline=pipeline) == 0
    (sample,) = open_shards(out)
    assert [data for _, data in sample.obs] == written["right"]
    assert sample.goal == written["right"][-1]
    assert np.array_equal(sample.actions, written["actions"].astype(np.float32))
    assert sample.meta["image"]["topic"] == "/right/image" and sample.meta["instruction"] is None


def test_main_process_imports_neither_ray_nor_torch(six_recordings, tmp_path, tiny_translator):
    code = (
        "import sys; from sketchify.cli import main; "
        f"rc = main(['relabel', {str(six_recordings)!r}, {str(tmp_path / 'o')!r}, '--translator', "
        f"{str(tiny_translator)!r}, '--workers', '2', '--batch-size', '2', '--no-progress']); "
        "print(rc, 'ray' in sys.modules, 'torch' in sys.modules)"
    )
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=REPO)
    from sketchify.relabel.config import usable_cores

    # The main process of a pooled run imports neither Ray nor torch (T runs in the workers).
    torch_in_main = usable_cores() < 2  # one core: one worker, in-process
    assert result.stdout.splitlines()[-1].split() == ["0", "False", str(torch_in_main)], result.stderr
    assert len(list(open_shards(tmp_path / "o"))) == 6


def test_resume_redoes_the_shards_of_changed_recordings_only(
    six_recordings, tmp_path, tiny_translator, caplog
):
    out = tmp_path / "out"
    assert _run([six_recordings], out, tiny_translator) == 0
    before = _files(out)
    changed = six_recordings / "ep0.mcap"  # in shard-000000 with ep1
    write_recording(six_recordings, "ep0", "mcap", seed=42)
    fresh = tmp_path / "fresh"
    assert _run([six_recordings], fresh, tiny_translator) == 0
    with caplog.at_level("WARNING", logger="sketchify"):
        summary = _summary([six_recordings], out, tiny_translator, resume=True)
    assert summary.exit_code == 0 and summary.reused_shards == 2
    assert f"shard-000000.tar: redoing it, {changed} changed since" in caplog.text
    after = _files(out)
    assert after == _files(fresh)  # the same as a fresh run on the changed inputs
    assert after["shard-000000.tar"] != before["shard-000000.tar"]
    assert after["shard-000001.tar"] == before["shard-000001.tar"]
    entry = next(i for i in read_manifest(out)["inputs"] if i["path"] == str(changed))
    assert entry["bytes"] == changed.stat().st_size and entry["mtime_ns"] == changed.stat().st_mtime_ns


def test_joined_parts_are_the_bytes_shardwriter_writes(six_recordings, tmp_path, tiny_translator):
    """A shard joined from parts (one episode each here) is byte for byte the tar that
    sketchify.shards.ShardWriter writes for the same samples."""
    from sketchify.shards import write_shard

    out = tmp_path / "out"
    assert _run([six_recordings], out, tiny_translator, episodes_per_shard=3, batch_size=1) == 0
    for entry in read_manifest(out)["shards"]:
        samples = list(open_shards(out / entry["name"]))
        assert len(samples) == 3
        write_shard(tmp_path / entry["name"], samples)
        assert (tmp_path / entry["name"]).read_bytes() == (out / entry["name"]).read_bytes()


def test_tar_headers_match_tarfile():
    import tarfile

    from sketchify.relabel.shard_writer import member_header

    for name, size in (("a.meta.json", 0), ("k" * 90 + ".obs.0001.jpg", 12345), ("ü.png", 7), ("x" * 120, 1)):
        info = tarfile.TarInfo(name)
        info.size, info.mtime, info.mode, info.uid, info.gid = size, 0, 0o644, 0, 0
        info.uname = info.gname = ""
        assert member_header(name, size) == info.tobuf(tarfile.PAX_FORMAT, "utf-8", "surrogateescape")


def test_planning_reads_indexes_only(tmp_path, monkeypatch):
    """Split by gap, the plan's counts come from the MCAP message indexes and the ROS 1 bag
    index: no chunk is decompressed, no image decoded."""
    from sketchify.episodes import reader, sources
    from sketchify.pipeline import EpisodesConfig
    from sketchify.relabel import find_inputs, make_plan

    inp = tmp_path / "IN"
    inp.mkdir()
    write_recording(inp, "a", "mcap", seed=1, n=6, gap_after=2)  # two episodes
    write_recording(inp, "b", "ros1", seed=2, n=6, gap_after=3)  # two episodes
    write_recording(inp, "c", "mcap", seed=3, n=3)

    def payload(*_a, **_k):
        raise AssertionError("planning read a message payload")

    monkeypatch.setattr(sources.McapSource, "_chunk_records", payload)
    monkeypatch.setattr(sources.RosbagsSource, "read", payload)
    monkeypatch.setattr(reader, "image_of", payload)
    pipeline = Pipeline().replace(episodes=EpisodesConfig(split="gap", gap_s=2.0))
    shards = make_plan(find_inputs([str(inp)], pipeline), pipeline, per_shard=4, per_part=2)
    assert [(s.labels, s.episodes) for s in shards] == [
        ([str(inp / "a.mcap"), str(inp / "b.bag")], 4),
        ([str(inp / "c.mcap")], 1),
    ]
    assert [[p.episodes for p in s.parts] for s in shards] == [[2, 2], [1]]


def _noise_recording(path: Path, frames: int, side: int = 768) -> Path:
    import cv2

    from sketchify.episodes.writer import RecordingWriter, header

    rng = np.random.default_rng(0)
    jpegs = [
        cv2.imencode(".jpg", rng.integers(0, 255, (side, side, 3), np.uint8))[1].tobytes()
        for _ in range(3)
    ]
    layout = {"dim": [{"label": f"a{i}", "size": 1, "stride": 1} for i in range(3)]}
    with RecordingWriter(path, "mcap") as w:
        for t in range(frames):
            ns = 1_700_000_000_000_000_000 + t * 100_000_000
            msg = {"header": header(ns, "cam"), "format": "jpeg", "data": jpegs[t % 3]}
            w.write("/camera/image/compressed", "sensor_msgs/msg/CompressedImage", ns, msg)
            act = {"layout": layout, "data": np.zeros(3, np.float32)}
            w.write("/action", "std_msgs/msg/Float32MultiArray", ns + 1_000_000, act)
    return path


_PEAK = (
    "import resource, sys; from sketchify.cli import main; rc = main(sys.argv[1:]); "
    "print(rc, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)"
)


@pytest.mark.slow
def test_peak_memory_does_not_follow_the_recording_length(tmp_path, tiny_translator):
    """A recording 25x longer (~100 MB of frames) leaves a worker's peak RSS where it was:
    frames wait in a temporary file and stream into the tar one at a time."""
    peaks = []
    for frames in (12, 320):
        inp = tmp_path / f"in{frames}"
        inp.mkdir()
        _noise_recording(inp / "long.mcap", frames)
        args = ["relabel", str(inp), str(tmp_path / f"out{frames}"), "--translator",
                str(tiny_translator), "--workers", "1", "--no-progress"]  # fmt: skip
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        result = subprocess.run([sys.executable, "-c", _PEAK, *args], capture_output=True, text=True, env=env, cwd=REPO)
        rc, peak_kb = result.stdout.splitlines()[-1].split()
        assert rc == "0", result.stderr
        peaks.append(int(peak_kb) / 1024)
    size_mb = (tmp_path / "in320" / "long.mcap").stat().st_size / 1e6
    assert size_mb > 80
    assert peaks[1] - peaks[0] < 0.25 * size_mb, (peaks, size_mb)


def _alive(pid: int) -> bool:
    """Running, not a zombie awaiting its reaper."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"
