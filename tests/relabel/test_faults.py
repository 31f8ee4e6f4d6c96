"""--engine ray on a cluster that loses nodes: Ray's own multi-node test cluster on this machine
(``ray.cluster_utils.Cluster``: a head with no CPUs, which runs the driver's side, and worker
nodes of one CPU each, each its own raylet and worker processes).

* A node removed (its raylet and workers killed) while it writes a part: Ray runs the lost
  tasks again on the node left, the job ends without --resume, and OUT is byte for byte a local
  run's (shards, manifest, failures.jsonl), with no part or attempt file left.
* Every node removed: the driver ends with one RelabelError line; --resume, once a node is
  back, ends identically.
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
import time
from pathlib import Path

import pytest
from procs import descendants, kill_all, stop_a_writer
from relabel_fixtures import write_recording

from sketchify.relabel import RelabelConfig, relabel
from sketchify.relabel.engines import ray as ray_engine
from sketchify.relabel.errors import RelabelError

# Opt-in (SKETCHIFY_RAY_FAULT_TESTS=1): a three-raylet cluster on two cores is slow under load.
# Quiet, each run passed in ~50 s (3 of 3, 2026-12-22); beside two CPU hogs one took 237 s and
# the every-node test once missed its 60 s bound. Stopped writers now die with their node
# (the first suspect for runs that stopped for minutes before).
pytestmark = pytest.mark.skipif(
    not os.environ.get("SKETCHIFY_RAY_FAULT_TESTS"),
    reason="Ray multi-node fault tests are opt-in (SKETCHIFY_RAY_FAULT_TESTS=1): too slow on a loaded 2-core machine",
)
ray = pytest.importorskip("ray")
cluster_utils = pytest.importorskip("ray.cluster_utils")

# Ray marks a node dead after this many failed health checks this far apart (defaults: 5 x 3 s).
HEALTH = {"health_check_period_ms": 500, "health_check_failure_threshold": 3,
          "health_check_initial_delay_ms": 0}


@pytest.fixture
def clusters():
    """Starts clusters (a head, no CPUs) on demand; each is shut down at the end."""
    made = []

    def start():
        if ray.is_initialized():  # the driver leaves the cluster before it
            ray.shutdown()
        made.append(cluster_utils.Cluster(initialize_head=True,
                                          head_node_args={"num_cpus": 0, "_system_config": HEALTH}))
        return made[-1]

    try:
        yield start
    finally:
        ray.shutdown()
        for c in made:
            c.shutdown()


def _connect(c, nodes: int) -> list:
    added = [c.add_node(num_cpus=1) for _ in range(nodes)]
    c.wait_for_nodes()
    if not ray.is_initialized():
        ray.init(address=c.address, include_dashboard=False, log_to_driver=False,
                 configure_logging=False)
    return added


def _recordings(root: Path, n: int) -> Path:
    root.mkdir()
    for i in range(n):
        # 1500 frames: a part takes a few tenths of a second, so the watcher sees one written
        # on the node it removes (at 24 frames a part was done in ~20 ms and CI saw none)
        write_recording(root, f"ep{i:02d}", "mcap", seed=i, n=1500, size=32)
    bad = root / "ep03.mcap"  # an input failure: one failures.jsonl line, never retried
    bad.write_bytes(bad.read_bytes()[:300])
    return root


def _config(inputs: Path, out: Path, translator: Path, engine: str, **kw) -> RelabelConfig:
    return RelabelConfig(inputs=(str(inputs),), out=str(out), translator=str(translator),
                         progress=False, engine=engine, episodes_per_shard=2, batch_size=1,
                         workers=1, **kw)


def _digests(out: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(out.iterdir())}


def _writer_on(node, out: Path) -> tuple[Path, list[int]] | None:
    """An attempt file (a part being written) that a worker process of ``node`` has open, and the
    workers holding it, stopped (SIGSTOP) so that the part cannot end before the node is removed."""
    raylet = node.all_processes.get("raylet")
    if not raylet:  # the node is gone (or the cluster shut down)
        return None
    return stop_a_writer(descendants(raylet[0].process.pid), list(out.glob("shard-*.tar.part*.*.tmp")))


class _Watcher:
    """A thread that ``watch`` runs in until it returns or ``stop()``."""

    def __init__(self, watch) -> None:
        self.done = threading.Event()
        self.thread = threading.Thread(target=watch, args=(self.done,), daemon=True)
        self.thread.start()

    def stop(self) -> None:
        self.done.set()
        self.thread.join(timeout=5)


def _remove_when_writing(c, nodes: list, out: Path, seen: list, deadline_s: float = 120) -> _Watcher:
    """Remove the first of ``nodes`` seen writing a part, its writer stopped there so that the
    timing cannot be lost on a fast or a loaded machine: that part's task is lost mid-write and
    has to run again elsewhere. ``seen`` gets (the attempt file, the node). (Whichever node: Ray
    need not give every node a part.)

    A lost node's processes all die at once, so the stopped writer is killed with it. Left
    stopped, it would outlive its raylet (a stopped process never sees the raylet go), and
    whatever of Ray's asked it something would wait on it."""

    def watch(done: threading.Event) -> None:
        deadline = time.monotonic() + deadline_s
        while time.monotonic() < deadline and not done.is_set():
            for node in nodes if out.is_dir() else ():
                if (found := _writer_on(node, out)) is not None:
                    seen.append((found[0], node))
                    kill_all(found[1])
                    c.remove_node(node, allow_graceful=False)
                    return
            time.sleep(0.005)

    return _Watcher(watch)


def _dead(node, timeout_s: float = 30) -> bool:
    """Whether Ray marks ``node`` dead within ``timeout_s`` (after HEALTH's missed checks)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not any(n["Alive"] for n in ray.nodes() if n["NodeID"] == node.node_id):
            return True
        time.sleep(0.2)
    return False


@pytest.mark.slow
def test_a_node_lost_mid_part_finishes_without_resume_same_bytes(tmp_path, tiny_translator, clusters):
    inputs = _recordings(tmp_path / "IN", 8)
    local = relabel(_config(inputs, tmp_path / "local", tiny_translator, "local"))
    cluster = clusters()
    nodes = _connect(cluster, 2)
    out = tmp_path / "ray"
    seen: list = []
    watcher = _remove_when_writing(cluster, nodes, out, seen)
    remote = relabel(_config(inputs, out, tiny_translator, "ray", address=cluster.address))
    watcher.stop()
    assert seen, "no part was being written on a removed node"
    assert _dead(seen[0][1])
    assert local.exit_code == remote.exit_code == 3
    assert _digests(out) == _digests(tmp_path / "local")  # no part or attempt file left either
    failures = (out / "failures.jsonl").read_text().splitlines()
    assert [json.loads(line)["path"] for line in failures] == [str(inputs / "ep03.mcap")]


@pytest.mark.slow
def test_every_node_lost_ends_with_one_line_then_resume_is_identical(
    tmp_path, tiny_translator, clusters, monkeypatch
):
    inputs = _recordings(tmp_path / "IN", 8)
    relabel(_config(inputs, tmp_path / "local", tiny_translator, "local"))
    monkeypatch.setattr(ray_engine, "NO_NODE_TIMEOUT_S", 3.0)
    cluster = clusters()
    (node,) = _connect(cluster, 1)
    out = tmp_path / "ray"
    seen: list = []
    watcher = _remove_when_writing(cluster, [node], out, seen)
    started = time.monotonic()
    with pytest.raises(RelabelError, match="no live Ray node") as err:
        relabel(_config(inputs, out, tiny_translator, "ray", address=cluster.address))
    took = time.monotonic() - started
    watcher.stop()
    assert seen and "\n" not in str(err.value) and "--resume" in str(err.value)
    # health checks (1.5 s here) + NO_NODE_TIMEOUT_S, with room for a loaded machine
    assert took < 60, took
    cluster = clusters()  # a fresh cluster
    _connect(cluster, 1)
    again = relabel(_config(inputs, out, tiny_translator, "ray", address=cluster.address, resume=True))
    assert again.exit_code == 3
    assert _digests(out) == _digests(tmp_path / "local")
