"""--engine ray: the same bytes, resume, failures and exit codes as the local engine.

Ray runs in-process here (``ray.init(num_cpus=2)``, as CI does); skipped where Ray is not
installed (``pip install -e ".[ray]"``; .ci/run installs it).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from relabel_fixtures import write_recording

from sketchify.relabel import RelabelConfig, relabel
from sketchify.shards import read_manifest

ray = pytest.importorskip("ray")

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def ray_cluster():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


def _files(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(out.iterdir())}


def _relabel(inputs, out, translator, engine, **kw):
    kw.setdefault("episodes_per_shard", 2)
    kw.setdefault("batch_size", 1)  # one episode per part: many tasks
    config = RelabelConfig(
        inputs=tuple(str(i) for i in inputs),
        out=str(out),
        translator=str(translator),
        progress=False,
        engine=engine,
        workers=kw.pop("workers", 2 if engine == "ray" else 1),
        **kw,
    )
    return relabel(config)


def test_ray_same_bytes_as_local(six_recordings, tmp_path, tiny_translator, ray_cluster):
    local = _relabel([six_recordings], tmp_path / "local", tiny_translator, "local")
    remote = _relabel([six_recordings], tmp_path / "ray", tiny_translator, "ray")
    assert local.exit_code == remote.exit_code == 0
    assert _files(tmp_path / "local") == _files(tmp_path / "ray")
    assert len({pid for _, pid in remote.workers}) == 2  # two Ray worker processes ran parts
    assert os.getpid() not in {pid for _, pid in remote.workers}


def test_ray_same_bytes_on_the_examples(tmp_path, tiny_translator, ray_cluster):
    bags = REPO / "examples" / "bags"
    local = _relabel([bags], tmp_path / "local", tiny_translator, "local", episodes_per_shard=3)
    remote = _relabel([bags], tmp_path / "ray", tiny_translator, "ray", episodes_per_shard=3)
    assert local.episodes == remote.episodes == 8
    assert _files(tmp_path / "local") == _files(tmp_path / "ray")


def test_ray_failures_resume_and_exit_code(six_recordings, tmp_path, tiny_translator, ray_cluster):
    bad = six_recordings / "ep0.mcap"
    bad.write_bytes(bad.read_bytes()[:300])
    local = _relabel([six_recordings], tmp_path / "local", tiny_translator, "local")
    remote = _relabel([six_recordings], tmp_path / "ray", tiny_translator, "ray")
    assert local.exit_code == remote.exit_code == 3
    assert _files(tmp_path / "local") == _files(tmp_path / "ray")  # failures.jsonl included
    assert json.loads((tmp_path / "ray" / "failures.jsonl").read_text())["path"] == str(bad)
    # A damaged shard and a kill -9 leftover: --resume on Ray redoes just that shard.
    out = tmp_path / "ray"
    before = _files(out)
    (out / "shard-000001.tar").write_bytes(b"\0" * 512)
    (out / "shard-000002.tar.part0000.tmp").write_bytes(b"half")
    again = _relabel([six_recordings], out, tiny_translator, "ray", resume=True)
    assert again.exit_code == 3 and again.reused_shards == 2
    assert _files(out) == before


def test_cli_engine_ray_with_a_progress_bar(six_recordings, tmp_path, tiny_translator, ray_cluster):
    out = tmp_path / "out"
    config = RelabelConfig(
        inputs=(str(six_recordings),), out=str(out), translator=str(tiny_translator),
        engine="ray", episodes_per_shard=2, progress=True,
    )  # fmt: skip
    assert relabel(config).exit_code == 0
    assert read_manifest(out)["totals"]["episodes"] == 6


def test_generated_episodes_same_bytes(tmp_path, tiny_translator, ray_cluster):
    inp = tmp_path / "IN"
    inp.mkdir()
    for i in range(24):
        write_recording(inp, f"gen{i:03d}", "mcap", seed=i, n=3, size=32)
    local = _relabel([inp], tmp_path / "local", tiny_translator, "local", episodes_per_shard=5, batch_size=2)
    remote = _relabel([inp], tmp_path / "ray", tiny_translator, "ray", episodes_per_shard=5, batch_size=2)
    assert local.episodes == remote.episodes == 24
    assert _files(tmp_path / "local") == _files(tmp_path / "ray")
