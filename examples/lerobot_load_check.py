"""Load a `sketchify export lerobot` dataset with LeRobot's own ``LeRobotDataset`` and decode every
frame of every image feature: the check that LeRobot's trainers can read the export.

lerobot is not one of sketchify's dependencies (it pins its own torch); run this with a Python
that has lerobot installed (docs/lerobot.md, "Checking an export with LeRobot itself"):

    HF_HUB_OFFLINE=1 python examples/lerobot_load_check.py datasets/sketch_goals [--video-backend pyav]
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", help="the exported dataset's directory")
    parser.add_argument("--video-backend", default="torchcodec", help="LeRobot's video backend")
    args = parser.parse_args(argv)
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except ImportError as err:
        print(f"lerobot_load_check: lerobot is not importable here ({err})", file=sys.stderr)
        return 2
    ds = LeRobotDataset("local/" + args.root.rstrip("/").rsplit("/", 1)[-1], root=args.root,
                        video_backend=args.video_backend)
    images = sorted(k for k in ds.features if k.startswith("observation.images."))
    print(f"{args.root}: {ds.num_episodes} episodes, {ds.num_frames} frames at {ds.fps} fps")
    print("image features:", ", ".join(images))
    print("other features:", ", ".join(sorted(set(ds.features) - set(images))))
    for i in range(len(ds)):  # every row's frame of every camera, as a trainer would ask for it
        item = ds[i]
        for key in images:
            if item[key].ndim != 3 or item[key].shape[0] != 3:
                print(f"row {i}: {key} has shape {tuple(item[key].shape)}, not (3, H, W)", file=sys.stderr)
                return 1
    print(f"decoded all {len(ds)} rows of {len(images)} image features")
    return 0


if __name__ == "__main__":
    sys.exit(main())
