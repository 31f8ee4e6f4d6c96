"""relabel's start-up: T described from its header, the forkserver started before planning, the
manifest journal's bytes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from relabel_fixtures import write_recording

from sketchify.goals.augment import choose_kind
from sketchify.relabel.config import RelabelConfig
from sketchify.relabel.engines import forkserver
from sketchify.relabel.outdir import ManifestJournal
from sketchify.relabel.worker import TranslatorSpec, describe_translator, header_info
from sketchify.shards import read_manifest
from sketchify.shards.manifest import encode_manifest

REPO = Path(__file__).resolve().parents[2]


def _python(code: str) -> list[str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=REPO
    )
    assert result.returncode == 0, result.stderr
    return result.stdout.splitlines()[-1].split()


def test_header_describes_t_as_loading_it_does(tiny_translator, tmp_path):
    for path in (str(tiny_translator), None):  # ours, and the bundled default
        for precision in ("auto", "fp32"):
            spec = TranslatorSpec(path, precision, 8, 1)
            assert header_info(spec) == describe_translator(spec)
    # bare weights (no metadata), a missing file, not safetensors: only loading T can tell
    import numpy as np
    from safetensors.numpy import save_file

    save_file({"model.1.weight": np.zeros((1,), np.float32)}, str(tmp_path / "bare.safetensors"))
    (tmp_path / "junk.pth").write_bytes(b"not a checkpoint")
    for name in ("bare.safetensors", "missing.safetensors", "junk.pth"):
        assert header_info(TranslatorSpec(str(tmp_path / name), "auto", 8, 1)) is None


def test_a_job_none_of_whose_goals_needs_t_never_imports_torch(tmp_path, tiny_translator):
    mix = "line=0.5,sobel=0.5"
    # a recording whose one episode draws sobel (A's draw: from the seed and the key only)
    name = next(
        f"rec{i}" for i in range(100) if choose_kind(0, f"rec{i}", {"line": 0.5, "sobel": 0.5}) == "sobel"
    )
    (tmp_path / "IN").mkdir()
    write_recording(tmp_path / "IN", name, "mcap", seed=1)
    out = tmp_path / "out"
    code = (
        "import sys; from sketchify.cli import main; "
        f"rc = main(['relabel', {str(tmp_path / 'IN')!r}, {str(out)!r}, '--translator', "
        f"{str(tiny_translator)!r}, '--goal-mix', {mix!r}, '--no-progress']); "
        "print(rc, 'torch' in sys.modules)"
    )
    assert _python(code) == ["0", "False"]
    # ... and the manifest still describes T exactly as a job that loads it
    manifest = read_manifest(out)
    loaded = describe_translator(TranslatorSpec(str(tiny_translator), "auto", 8, 1))
    assert manifest["translator"]["sha256"] == loaded.sha256
    assert manifest["translator"]["config"] == loaded.config


def test_forkserver_started_early_and_stopped_when_the_plan_has_one_part(tmp_path, tiny_translator):
    """Two files, one recording: the config asks for a pool, the plan has one part."""
    (tmp_path / "IN").mkdir()
    write_recording(tmp_path / "IN", "only", "mcap", seed=2)
    (tmp_path / "IN" / "notes.txt").write_text("not a recording")
    config = {"inputs": [str(tmp_path / "IN")], "out": str(tmp_path / "out"),
              "translator": str(tiny_translator), "workers": 2, "progress": False}  # fmt: skip
    code = (
        "import json, os, sys\n"
        "from multiprocessing import forkserver as fs\n"
        "from sketchify.relabel import RelabelConfig, relabel\n"
        f"config = RelabelConfig(**json.loads({json.dumps(config)!r}))\n"
        "import sketchify.relabel.engines.forkserver as early\n"
        "orig = early.prestart\n"
        "seen = []\n"
        "early.prestart = lambda c: seen.append(orig(c)) or seen[-1]\n"
        "s = relabel(config)\n"
        "print(seen[0], fs._forkserver._forkserver_pid, s.episodes, len(s.workers))\n"
    )
    from sketchify.relabel.config import usable_cores

    started, pid, episodes, workers = _python(code)
    assert started == str(usable_cores() >= 2)
    assert pid == "None"  # stopped (killed) before it forked anyone
    assert (episodes, workers) == ("1", "1")  # in-process


def test_prestart_guess(tmp_path):
    (tmp_path / "a").mkdir()
    write_recording(tmp_path / "a", "one", "mcap", seed=0)
    one = RelabelConfig(inputs=(str(tmp_path / "a"),), out=str(tmp_path / "o"), workers=2)
    assert not forkserver._several_files(one.inputs)
    write_recording(tmp_path / "a", "two", "mcap", seed=1)
    assert forkserver._several_files(one.inputs)
    assert not forkserver.prestart(RelabelConfig(inputs=one.inputs, out=one.out, workers=1))
    assert not forkserver.prestart(
        RelabelConfig(inputs=one.inputs, out=one.out, workers=2, engine="ray")
    )


def test_manifest_journal_writes_what_encode_manifest_writes(tmp_path):
    def entry(i: int) -> dict:
        return {"name": f"shard-{i:06d}.tar", "keys": [f"é{i}", "b\nc"], "failures": [],
                "sha256": "0" * 64, "bytes": 10240, "episodes": 2, "steps": 10,
                "recordings": [f"/in/rec{i}.mcap"]}  # fmt: skip

    manifest = {"version": 1, "config": {"pipeline": {"name": "x", "shards": []}}, "inputs": [],
                "planned_shards": 3, "complete": False, "shards": []}  # fmt: skip
    journal = ManifestJournal(tmp_path)
    entries = [entry(i) for i in range(3)]
    for n in range(4):
        manifest["shards"] = entries[:n]
        journal.write(manifest)
        assert (tmp_path / "manifest.json").read_bytes() == encode_manifest(manifest)
    manifest["complete"] = True  # a top-level value replaced: encoded again
    assert journal.encode(manifest) == encode_manifest(manifest)


def _settings(out: Path, translator: Path):
    from sketchify.pipeline import Pipeline
    from sketchify.relabel.worker import WorkerSettings

    info = describe_translator(TranslatorSpec(str(translator), "auto", 2, 1))
    spec = TranslatorSpec(str(translator), info.precision, 2, 1)
    return WorkerSettings(str(out), Pipeline(), 0, spec, info.sha256)


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def test_a_part_read_ahead_gives_the_bytes_and_failures_of_one_read_by_its_worker(
    six_recordings, tmp_path, tiny_translator
):
    import dataclasses
    import pickle

    from sketchify.pipeline import Pipeline
    from sketchify.relabel.plan import find_inputs, make_plan
    from sketchify.relabel.shard_writer import part_name
    from sketchify.relabel.worker import read_part, run_part

    parts = [p for s in make_plan(find_inputs([str(six_recordings)]), Pipeline(), 6, 3) for p in s.parts]
    assert len(parts) == 2 and len(parts[0].recordings) == 3
    _truncate(six_recordings / "ep1.bag")  # a failure in the middle of a part
    live, ahead = tmp_path / "live", tmp_path / "ahead"
    for out in (live, ahead):
        out.mkdir()
    failed, made = [], 0
    for part in parts:
        a = run_part(_settings(live, tiny_translator), part)
        failed += [f.path for f in a.failures]
        path = tmp_path / f"part{part.shard}.{part.index}.pickle"
        read = read_part(part, Pipeline(), 0)
        made += sum(1 for e in read.events if isinstance(e, tuple) and e[2] is not None)
        path.write_bytes(pickle.dumps(read))
        b = run_part(_settings(ahead, tiny_translator), part, str(path))
        assert not path.exists()  # used up
        assert dataclasses.replace(a, peak_rss_kb=0) == dataclasses.replace(b, peak_rss_kb=0)
        name = part_name(f"shard-{part.shard:06d}.tar", part.index)
        assert (live / name).read_bytes() == (ahead / name).read_bytes()
    assert failed == [str(six_recordings / "ep1.bag")]
    assert made > 0  # samples whose goal needs no T were made ahead, and written as made


def test_pool_with_every_part_read_ahead_is_byte_identical(six_recordings, tmp_path, tiny_translator):
    """The main process reads parts until the first worker is up: here as if it never were."""
    from sketchify.pipeline import Pipeline
    from sketchify.relabel.config import usable_cores
    from sketchify.relabel.engines.local import LocalEngine
    from sketchify.relabel.plan import find_inputs, make_plan
    from sketchify.relabel.shard_writer import assemble_shard

    _truncate(six_recordings / "more" / "ep4.mcap")  # a failure replayed, too
    shards = make_plan(find_inputs([str(six_recordings)]), Pipeline(), 2, 1)
    parts = [p for s in shards for p in s.parts]
    outs = {}
    for workers in (1, min(2, usable_cores())):
        out = outs[workers] = tmp_path / f"w{workers}"
        out.mkdir()
        engine = LocalEngine(TranslatorSpec(str(tiny_translator), "auto", 1, 1), workers)
        try:
            engine._workers_up = lambda: False  # the first worker never up: every part is read here
            engine.read_ahead(Pipeline(), 0, parts)
            # ROS 2 bags are directories: their parts are left to the workers
            files = sum(all(Path(r.path).is_file() for r in p.recordings) for p in parts)
            assert 0 < files < len(parts)
            assert len(engine._read) == (files if engine._pool is not None else 0)
            info = engine.describe()
            results = {(r.shard, r.index): r for r in engine.run(_settings(out, tiny_translator), parts)}
        finally:
            engine.close()
        assert info.sha256 is not None
        for s in shards:
            assemble_shard(out, s.name, s.labels, [results[s.index, p.index] for p in s.parts])
    assert {p.name: p.read_bytes() for p in outs[1].iterdir()} == {
        p.name: p.read_bytes() for p in outs[max(outs)].iterdir()
    }


def _collector_state(_: int) -> tuple[int, bool]:
    import gc

    return gc.get_freeze_count(), gc.isenabled()


def test_forkserver_workers_start_from_a_frozen_heap_with_the_collector_on():
    """The forkserver imports with the collector off and freezes its heap before forking, so a
    worker's first full collection does not copy every page of torch's objects."""
    import multiprocessing

    import pytest

    if "forkserver" not in multiprocessing.get_all_start_methods():
        pytest.skip("no forkserver on this platform")
    ctx = forkserver.context(False)  # the readers' preload, without torch: fast
    try:
        with ctx.Pool(1) as pool:
            frozen, enabled = pool.map(_collector_state, [0])[0]
    finally:
        forkserver.stop()
    assert enabled, "the collector must be back on in the workers"
    assert frozen > 10_000, f"only {frozen} objects frozen: the preload heap was not frozen"
