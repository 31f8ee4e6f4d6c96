"""Record expert demonstrations as real recordings (MCAP, ROS 2 bags, ROS 1 bags).

One recording per episode, named ``<task>-<seed>``, written with the episodes package's
RecordingWriter so the rest of the pipeline reads them exactly as a robot's bags. Topics:

  /camera/image/compressed  sensor_msgs/msg/CompressedImage  JPEG of the head camera, per step
  /action                   std_msgs/msg/Float32MultiArray   11 dims, one labelled layout dim each
  /instruction              std_msgs/msg/String              once, at the first step
  /joint_states             sensor_msgs/msg/JointState       Panda arm + finger joints, per step
  /object_poses             std_msgs/msg/String              JSON: objects, drawers, end effector

Header stamps and log times are the control steps (5 Hz) from a fixed epoch, so the same seed
gives the same bytes. Messages are buffered while the expert runs and written only when it
succeeded; the file appears atomically (temporary name, fsync, rename).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sketchify.sim.errors import SceneError, SimError
from sketchify.sim.scene import TASKS, Scene, build_world, sample_scene
from sketchify.sim.skills import COUNTER_XY, Perturbation, carry_start, over_counter, rollout
from sketchify.sim.world import CONTROL_HZ, DRAWERS, JOINT_NAMES, World

EPOCH_NS = 1_700_000_000 * 1_000_000_000
STEP_NS = 1_000_000_000 // CONTROL_HZ
FORMATS = ("mcap", "ros2", "ros1")
TOPICS = {
    "image": "/camera/image/compressed",
    "action": "/action",
    "instruction": "/instruction",
    "joints": "/joint_states",
    "poses": "/object_poses",
}


# Where a wide start puts the hand (world x, y, z of the point between the fingertips): over the
# whole counter, at least 5 cm above the tallest catalogue item (a 17 cm bottle).
WIDE_START = (*COUNTER_XY, (0.22, 0.42))
# Where a near start puts it: low beside the target, past the reach of its fingers (its
# footprint radius plus NEAR_START_GAP metres away) and clear of every other object, at a
# fingertip height of NEAR_START_Z. It is where a policy that misjudges the last centimetres
# ends up (closing on the counter a hand's width from the object), and the way out of it is
# what the funnel expert shows: up the cone and in.
NEAR_START_GAP = (0.04, 0.12)
NEAR_START_Z = (0.03, 0.10)
NEAR_START_CLEAR = 0.06  # m between the hand and any other object's footprint


@dataclass(frozen=True)
class RecordConfig:
    image_size: int = 256
    fmt: str = "mcap"
    distractors: int = 0
    jpeg_quality: int = 90
    noise_m: float = 0.0  # DART noise on the executed position deltas (see skills.Perturbation)
    noise_rate: float = 0.5
    # Fraction of episodes whose gripper closes for a few steps on the way to the object while the
    # labels say open (see skills.Perturbation): how to recover from closing too early.
    false_close: float = 0.0
    # Fraction of episodes whose hand starts anywhere in WIDE_START instead of the scene's own
    # start: approaches from every side and height, so a policy that drifts off the demonstrated
    # path has seen the way back to the object from there.
    wide_start: float = 0.0
    # Fraction of episodes whose hand starts low beside the target (NEAR_START_*): recovery from
    # a near miss. Drawn from the same seeded number as wide_start, so the two never overlap.
    near_start: float = 0.0
    # Fraction of episodes recorded from the carry phase on: the expert grasps and lifts the
    # object unrecorded, the hand is moved a few steps aside (skills.carry_start), and the
    # recording shows carrying it to the spot and setting it down from there. Its own segment
    # of the same seeded number as wide_start and near_start.
    carry_start: float = 0.0

    def __post_init__(self) -> None:
        if self.fmt not in FORMATS:
            raise SimError(f"format {self.fmt!r}: must be one of {', '.join(FORMATS)}")
        if not 16 <= self.image_size <= 1024:
            raise SimError(f"image size {self.image_size}: must be 16..1024")
        if not 1 <= self.jpeg_quality <= 100:
            raise SimError(f"jpeg quality {self.jpeg_quality}: must be 1..100")
        Perturbation(self.noise_m, self.noise_rate, false_close=self.false_close)  # checks them
        if not 0.0 <= self.wide_start <= 1.0:
            raise SimError(f"wide start {self.wide_start}: must be a fraction in [0, 1]")
        if not 0.0 <= self.near_start <= 1.0 - self.wide_start:
            raise SimError(f"near start {self.near_start}: must be a fraction in [0, 1 - wide start]")
        if not 0.0 <= self.carry_start <= 1.0 - self.wide_start - self.near_start:
            raise SimError(f"carry start {self.carry_start}: must be a fraction in [0, 1 - wide start - near start]")

    def start(self, scene: Scene, seed: int) -> Scene:
        """``scene``, or with ``wide_start`` of the seeds its hand moved to a seeded spot of
        WIDE_START, with ``near_start`` of them low beside the target (a down-facing hand only:
        the drawer skills start facing the cabinet)."""
        if scene.ee_forward:
            return scene
        kind, rng = self._start_kind(seed)
        if kind == "wide":
            ee = tuple(float(rng.uniform(lo, hi)) for lo, hi in WIDE_START)
            return dataclasses.replace(scene, ee_start=ee)
        if kind == "near":
            near = near_start(scene, rng)
            return scene if near is None else dataclasses.replace(scene, ee_start=near)
        return scene

    def carries(self, scene: Scene, seed: int) -> bool:
        """Whether the episode of ``seed`` is recorded from its carry phase (move_near only: the
        skill whose plan has one on the counter)."""
        return scene.task == "move_near" and self._start_kind(seed)[0] == "carry"

    def _start_kind(self, seed: int) -> tuple[str, np.random.Generator]:
        """"wide", "near", "carry" or "own" for the episode of ``seed``: the segment of
        [wide | near | carry | own] its one seeded number falls in, and the generator that drew
        it (the start's position is drawn from it next)."""
        rng = np.random.default_rng([seed, 7])
        u = rng.random()
        for kind, edge in (("wide", self.wide_start), ("near", self.wide_start + self.near_start),
                           ("carry", self.wide_start + self.near_start + self.carry_start)):
            if u < edge:
                return kind, rng
        return "own", rng

    def perturbation(self, seed: int) -> Perturbation | None:
        """The DART noise and false closes of the episode of ``seed`` (None without either)."""
        if self.noise_m <= 0 and self.false_close <= 0:
            return None
        return Perturbation(self.noise_m, self.noise_rate, seed, false_close=self.false_close)


def near_start(scene: Scene, rng: np.random.Generator, tries: int = 24) -> tuple[float, float, float] | None:
    """A seeded hand position low beside ``scene``'s target on the counter (NEAR_START_*), or
    None when the target is not on the counter or no direction around it is clear."""
    from sketchify.sim.catalogue import item

    if scene.target is None or scene.placements[scene.target].pose == "drawer":
        return None
    target = scene.placements[scene.target]
    others = [(pl.x, pl.y, item(pl.name).radius + NEAR_START_CLEAR)
              for i, pl in enumerate(scene.placements) if i != scene.target and pl.pose != "drawer"]
    for _ in range(tries):
        angle = float(rng.uniform(-np.pi, np.pi))
        r = item(target.name).radius + float(rng.uniform(*NEAR_START_GAP))
        x, y = target.x + r * np.cos(angle), target.y + r * np.sin(angle)
        z = float(rng.uniform(*NEAR_START_Z))
        if over_counter(x, y) and all(np.hypot(x - ox, y - oy) >= keep for ox, oy, keep in others):
            return float(x), float(y), z
    return None


@dataclass
class Timings:
    """Seconds spent per part of recording one episode (for benchmarks/sim_bench.py)."""

    physics: float = 0.0
    rendering: float = 0.0
    encoding: float = 0.0
    writing: float = 0.0


@dataclass(frozen=True)
class EpisodeResult:
    name: str
    task: str
    seed: int
    success: bool
    steps: int
    path: str | None
    instruction: str
    timings: Timings = field(default_factory=Timings)


def episode_name(task: str, seed: int) -> str:
    return f"{task}-{seed}"


def object_poses_json(world: World) -> str:
    """The privileged state an evaluator needs, as compact JSON with rounded numbers."""
    objects = []
    for obj in world.objects:
        pos, orn = world.object_pose(obj)
        objects.append({
            "name": obj.item.name, "instance": obj.instance,
            "position": [round(float(v), 5) for v in pos],
            "orientation": [round(float(v), 5) for v in orn],
        })
    ee_pos, ee_orn = world.ee_pose()
    state = {
        "objects": objects,
        "drawers": {name: round(world.drawer_opening(name), 5) for name in DRAWERS},
        "end_effector": {"position": [round(float(v), 5) for v in ee_pos],
                         "orientation": [round(float(v), 5) for v in ee_orn]},
        "held": world.held() is not None,
    }
    return json.dumps(state, sort_keys=True, separators=(",", ":"))


def encode_jpeg(rgb: np.ndarray, quality: int) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise SimError("JPEG encoding failed")
    return buf.tobytes()


def _messages(world: World, t: int, action: np.ndarray, jpeg: bytes, scene: Scene) -> list[tuple[str, str, dict[str, Any]]]:
    from sketchify.episodes.writer import header
    from sketchify.sim.skills import ACTION_NAMES

    stamp = EPOCH_NS + t * STEP_NS
    hdr = header(stamp, "head_camera")
    pos, vel, eff = world.joint_state()
    msgs = [
        (TOPICS["image"], "sensor_msgs/msg/CompressedImage", {"header": hdr, "format": "jpeg", "data": jpeg}),
        (TOPICS["action"], "std_msgs/msg/Float32MultiArray", {
            "layout": {"dim": [{"label": n, "size": 1, "stride": 1} for n in ACTION_NAMES], "data_offset": 0},
            "data": np.asarray(action, dtype=np.float32),
        }),
        (TOPICS["joints"], "sensor_msgs/msg/JointState", {
            "header": header(stamp, "panda_link0"), "name": list(JOINT_NAMES),
            "position": pos, "velocity": vel, "effort": eff,
        }),
        (TOPICS["poses"], "std_msgs/msg/String", {"data": object_poses_json(world)}),
    ]
    if t == 0:
        msgs.insert(1, (TOPICS["instruction"], "std_msgs/msg/String", {"data": scene.instruction}))
    return msgs


def _fsync_tree(path: Path) -> None:
    files = [path] if path.is_file() else [p for p in sorted(path.rglob("*")) if p.is_file()]
    for f in files:
        with open(f, "rb+") as fh:
            os.fsync(fh.fileno())


def write_recording(path: Path, fmt: str, messages: list[tuple[int, str, str, dict[str, Any]]]) -> None:
    """Write (stamp, topic, type, fields) messages to ``path`` atomically."""
    from sketchify.episodes.writer import RecordingWriter

    writer_fmt = {"mcap": "mcap", "ros2": "ros2", "ros1": "ros1"}[fmt]
    tmp = path.with_name(f".{path.name}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp) if tmp.is_dir() else tmp.unlink()
    try:
        with RecordingWriter(tmp, writer_fmt) as writer:
            for stamp, topic, msgtype, fields in messages:
                writer.write(topic, msgtype, stamp, fields)
        _fsync_tree(tmp)
        if path.exists():
            shutil.rmtree(path) if path.is_dir() else path.unlink()
        os.replace(tmp, path)
    except BaseException:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True) if tmp.is_dir() else tmp.unlink()
        raise
    if fmt == "ros2":
        # rosbags names the storage file after the directory it was written in: rename it.
        for f in path.iterdir():
            if f.name.startswith(tmp.name):
                f.rename(path / f.name.replace(tmp.name, path.name, 1))
        meta = path / "metadata.yaml"
        if meta.exists():
            meta.write_text(meta.read_text().replace(tmp.name, path.name))


def recording_path(out: Path, name: str, fmt: str) -> Path:
    return out / (name + {"mcap": ".mcap", "ros1": ".bag", "ros2": ""}[fmt])


def record_episode(
    task: str, seed: int, out: Path | None, config: RecordConfig, render: bool = True
) -> EpisodeResult:
    """Run the expert on ``sample_scene(task, seed)``; write the recording when it succeeded
    (``out`` None: run and time only; ``render`` False as well: physics only, no camera)."""
    if out is not None and not render:
        raise SimError("a recording needs its camera frames: render must be on when writing")
    try:
        scene = config.start(sample_scene(task, seed, distractors=config.distractors), seed)
    except SceneError as err:  # one crowded seed is a skipped episode, not a stopped run
        logging.getLogger("sketchify.sim").warning("%s: %s skipped", err, task)
        return EpisodeResult(episode_name(task, seed), task, seed, False, 0, None, "", Timings())
    timings = Timings()
    buffered: list[tuple[int, str, str, dict[str, Any]]] = []
    world = build_world(scene, config.image_size)
    steps = 0
    try:
        def on_step(t: int, action: np.ndarray) -> None:
            nonlocal steps
            steps = t + 1
            if not render:
                return
            t0 = time.perf_counter()
            rgb, _ = world.render()
            t1 = time.perf_counter()
            jpeg = encode_jpeg(rgb, config.jpeg_quality)
            t2 = time.perf_counter()
            for topic, msgtype, fields in _messages(world, t, action, jpeg, scene):
                buffered.append((EPOCH_NS + t * STEP_NS, topic, msgtype, fields))
            timings.rendering += t1 - t0
            timings.encoding += t2 - t1

        t_start = time.perf_counter()
        prelude = carry_start(seed) if config.carries(scene, seed) else None
        ok = rollout(scene, world, on_step, config.perturbation(seed), prelude)
        timings.physics = time.perf_counter() - t_start - timings.rendering - timings.encoding
    finally:
        world.close()
    name = episode_name(task, seed)
    path = None
    if ok and out is not None:
        t0 = time.perf_counter()
        path = recording_path(out, name, config.fmt)
        write_recording(path, config.fmt, buffered)
        timings.writing = time.perf_counter() - t0
    return EpisodeResult(name, task, seed, ok, steps, None if path is None else str(path), scene.instruction, timings)


def plan_episodes(task: str, episodes: int, seed: int) -> list[tuple[str, int]]:
    """(task, seed) per episode: ``all`` cycles through the six skills."""
    if task != "all" and task not in TASKS:
        raise SimError(f"unknown task {task!r} (known: all, {', '.join(TASKS)})")
    tasks = TASKS if task == "all" else (task,)
    return [(tasks[i % len(tasks)], seed + i) for i in range(episodes)]


def _record_star(args: tuple[str, int, str | None, RecordConfig, bool]) -> EpisodeResult:
    task, seed, out, config, render = args
    return record_episode(task, seed, None if out is None else Path(out), config, render)


def record_many(
    plan: list[tuple[str, int]], out: Path | None, config: RecordConfig, workers: int = 1, progress: Any = None,
    render: bool = True,
) -> list[EpisodeResult]:
    """Record every (task, seed) of ``plan``; results in plan order whatever ``workers``."""
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    jobs = [(task, seed, None if out is None else str(out), config, render) for task, seed in plan]
    results: list[EpisodeResult] = []
    if workers <= 1:
        for job in jobs:
            results.append(_record_star(job))
            if progress is not None:
                progress.update(1)
        return results
    import multiprocessing as mp
    from concurrent.futures.process import BrokenProcessPool

    from sketchify.pools import finished, submit_all, worker_pool

    # A worker that dies (killed, out of memory) fails the run (sketchify/pools.py).
    with worker_pool(workers, mp.get_context("spawn")) as pool:
        try:
            futures = submit_all(pool, _record_star, [(job,) for job in jobs])
            for future in finished(pool, futures, ordered=True):  # plan order
                results.append(future.result())
                if progress is not None:
                    progress.update(1)
        except BrokenProcessPool:
            raise SimError(f"a sim record worker process died (killed, or out of memory?) after "
                           f"{len(results)} of {len(jobs)} episodes") from None
    return results
