"""``sketchify export lerobot SHARDS DEST``: relabelled shards -> a LeRobot v3.0 dataset."""

from __future__ import annotations

import argparse

HELP = "relabelled shards -> a LeRobot v3.0 dataset (video, actions, state, goal sketch and image)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="target", metavar="FORMAT", required=True)
    p = sub.add_parser("lerobot", help="LeRobot v3.0 (parquet + MP4), loadable without sketchify")
    p.add_argument("shards", metavar="SHARDS", help="relabel output directory (or one shard .tar)")
    p.add_argument("dest", metavar="DEST", help="the dataset root to write (must not exist, or be empty)")
    p.add_argument("--fps", type=int, default=None, help="frame rate (default: from the shards' stamps)")
    p.add_argument("--vcodec", choices=("h264", "av1", "mpeg4"), default="h264", help="video codec (default h264)")
    p.add_argument(
        "--camera-key", default="observation.images.top",
        help="feature name of the observation video (default observation.images.top)",
    )  # fmt: skip
    p.add_argument(
        "--goal", choices=("sketch", "image", "both"), default="both",
        help="goal video keys to write: observation.images.goal_sketch, observation.images.goal_image or both (default both)",
    )  # fmt: skip
    p.add_argument("--robot-type", default=None, help="info.json robot_type (default null)")
    p.add_argument("--overwrite", action="store_true", help="replace DEST if it holds files")


def run(args: argparse.Namespace) -> int:
    from sketchify.export import ExportConfig, export_lerobot

    config = ExportConfig(
        shards=args.shards, dest=args.dest, fps=args.fps, vcodec=args.vcodec,
        camera_key=args.camera_key, robot_type=args.robot_type, overwrite=args.overwrite, goal=args.goal,
    )  # fmt: skip
    print(export_lerobot(config).line())
    return 0
