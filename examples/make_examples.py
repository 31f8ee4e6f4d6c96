"""Make ``examples/bags/``: small synthetic tabletop recordings in every format sketchify reads.

Each recording is one episode: a gripper (grey disc) moves to a coloured block and pushes it
across a wooden table; the camera sees it from above. Topics, as a real robot would record them:

- ``/camera/image/compressed`` sensor_msgs/msg/CompressedImage, JPEG, header stamps, 10 Hz
- ``/action``                  std_msgs/msg/Float32MultiArray, the 11-dim RT-1 action, one
                               labelled ``layout.dim`` per element (x, y, z, roll, ..., mode)
- ``/instruction``             std_msgs/msg/String, once at the start

Usage::

    python examples/make_examples.py [--out examples/bags] [--frames 24] [--size 160x128]

The same arguments give the same recordings (every random draw is seeded by the recording name).
"""

from __future__ import annotations

import argparse
import hashlib
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

ACTION_NAMES = (
    "x", "y", "z", "roll", "pitch", "yaw", "gripper", "base_x", "base_y", "base_yaw", "mode",
)  # fmt: skip
IMAGE_TOPIC = "/camera/image/compressed"
START_NS = 1_700_000_000_000_000_000
PERIOD_NS = 100_000_000  # 10 Hz


@dataclass(frozen=True)
class Scene:
    """One episode's layout: the block to push, where to, and the distractors."""

    name: str
    instruction: str
    block_bgr: tuple[int, int, int]
    start: tuple[float, float]  # block centre, fractions of the image
    target: tuple[float, float]
    distractors: tuple[tuple[tuple[int, int, int], tuple[float, float]], ...]


# (recording name, format): one per format the readers support.
EXAMPLES: tuple[tuple[Scene, str], ...] = (
    (
        Scene("push_red_left", "push the red block to the left", (40, 40, 210), (0.62, 0.55),
              (0.28, 0.55), (((200, 120, 30), (0.35, 0.25)), ((40, 170, 60), (0.78, 0.8)))),
        "ros1",
    ),
    (
        Scene("push_blue_up", "push the blue block to the top of the table", (200, 110, 30),
              (0.45, 0.7), (0.45, 0.3), (((40, 40, 210), (0.8, 0.3)),)),
        "ros2",
    ),
    (
        Scene("push_green_right", "move the green block right", (50, 170, 60), (0.3, 0.4),
              (0.72, 0.45), (((30, 200, 230), (0.5, 0.8)), ((200, 110, 30), (0.2, 0.8)))),
        "ros2-mcap",
    ),
    (
        Scene("push_yellow_down", "push the yellow block towards the camera", (30, 200, 230),
              (0.55, 0.3), (0.6, 0.72), (((40, 40, 210), (0.2, 0.35)),)),
        "mcap",
    ),
)  # fmt: skip


def _rng(name: str) -> np.random.Generator:
    return np.random.default_rng(
        int.from_bytes(hashlib.sha256(name.encode()).digest()[:8], "little")
    )


def _table(width: int, height: int, rng: np.random.Generator) -> np.ndarray:
    """A wooden table top: brown with faint horizontal grain."""
    img = np.empty((height, width, 3), np.uint8)
    img[:] = (70, 110, 150)  # BGR brown
    for y in range(0, height, 6):
        shade = int(rng.integers(-5, 6))  # faint: a sketch should show objects, not grain
        img[y : y + 3] = np.clip(img[y : y + 3].astype(int) + shade, 0, 255)
    return img


def _trajectory(scene: Scene, frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(gripper, block) centres per frame, fractions: reach the block, then push it."""
    reach = max(2, frames // 3)
    start, target = np.array(scene.start), np.array(scene.target)
    push_dir = (target - start) / (np.linalg.norm(target - start) + 1e-9)
    contact = start - push_dir * 0.09
    home = np.array([0.5, 0.08])
    gripper = np.zeros((frames, 2))
    block = np.zeros((frames, 2))
    for t in range(frames):
        if t < reach:
            a = t / (reach - 1)
            gripper[t] = home + (contact - home) * a
            block[t] = start
        else:
            a = (t - reach + 1) / (frames - reach)
            block[t] = start + (target - start) * a
            gripper[t] = block[t] - push_dir * 0.09
    return gripper, block


def render(scene: Scene, frames: int, width: int, height: int) -> list[np.ndarray]:
    """The episode's camera frames, BGR uint8."""
    rng = _rng(scene.name)
    table = _table(width, height, rng)
    gripper, block = _trajectory(scene, frames)
    side = max(6, width // 9)
    images = []
    for t in range(frames):
        img = table.copy()
        for color, (fx, fy) in scene.distractors:
            cx, cy = int(fx * width), int(fy * height)
            cv2.rectangle(
                img, (cx - side // 2, cy - side // 2), (cx + side // 2, cy + side // 2), color, -1
            )
        bx, by = int(block[t][0] * width), int(block[t][1] * height)
        cv2.rectangle(
            img,
            (bx - side // 2, by - side // 2),
            (bx + side // 2, by + side // 2),
            scene.block_bgr,
            -1,
        )
        gx, gy = int(gripper[t][0] * width), int(gripper[t][1] * height)
        cv2.circle(img, (gx, gy), side // 2, (150, 150, 150), -1, lineType=cv2.LINE_AA)
        cv2.circle(img, (gx, gy), side // 2, (60, 60, 60), 1, lineType=cv2.LINE_AA)
        images.append(img)
    return images


def actions(scene: Scene, frames: int) -> np.ndarray:
    """float32 (T, 11) RT-1 actions: the gripper's next displacement (x, y), gripper closed
    while pushing, mode 0 (continue) and 1 on the last step (terminate; docs/actions.md); a
    little noise as a teleoperator would make."""
    gripper, _ = _trajectory(scene, frames)
    delta = np.diff(gripper, axis=0, append=gripper[-1:])
    out = np.zeros((frames, len(ACTION_NAMES)), np.float32)
    out[:, 0:2] = delta * 0.5  # metres on a 0.5 m table
    out[:, 5] = _rng(scene.name + "/yaw").normal(0.0, 0.01, frames)
    out[frames // 3 :, 6] = 1.0
    out[-1, 10] = 1.0
    return out


def write_recording(
    path: Path, fmt: str, scene: Scene, frames: int, width: int, height: int, quality: int = 90
) -> None:
    from sketchify.episodes.writer import RecordingWriter, header

    images = render(scene, frames, width, height)
    acts = actions(scene, frames)
    layout = {"dim": [{"label": n, "size": 1, "stride": 1} for n in ACTION_NAMES]}
    with RecordingWriter(path, fmt) as w:
        w.write("/instruction", "std_msgs/msg/String", START_NS, {"data": scene.instruction})
        for t, img in enumerate(images):
            stamp = START_NS + t * PERIOD_NS
            ok, jpeg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
            if not ok:
                raise RuntimeError("JPEG encoding failed")
            w.write(
                IMAGE_TOPIC,
                "sensor_msgs/msg/CompressedImage",
                stamp,
                {"header": header(stamp, "camera"), "format": "jpeg", "data": jpeg.tobytes()},
            )
            # The action is logged a few ms after the frame it answers, as a controller would.
            w.write(
                "/action",
                "std_msgs/msg/Float32MultiArray",
                stamp + 3_000_000,
                {"layout": layout, "data": acts[t]},
            )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out",
        type=Path,
        default=Path(__file__).parent / "bags",
        help="output directory (its synthetic recordings are replaced, other files kept)",
    )
    parser.add_argument("--frames", type=int, default=24, help="frames per episode")
    parser.add_argument("--size", default="160x128", help="image size WxH")
    parser.add_argument("--quality", type=int, default=90, help="JPEG quality")
    args = parser.parse_args(argv)
    width, height = (int(v) for v in args.size.lower().split("x"))
    from sketchify.episodes.writer import default_path

    args.out.mkdir(parents=True, exist_ok=True)
    for scene, fmt in EXAMPLES:
        path = default_path(args.out, scene.name, fmt)
        if path.is_dir():  # the simulator's examples live beside these: replace only our own
            shutil.rmtree(path)
        path.unlink(missing_ok=True)
        write_recording(path, fmt, scene, args.frames, width, height, args.quality)
        print(f"{path} ({fmt})")
    total = sum(p.stat().st_size for p in args.out.rglob("*") if p.is_file())
    print(f"{len(EXAMPLES)} recordings, {total / 1e6:.2f} MB", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
