"""``sketchify inspect PATH...``: formats, topics, image stream and episodes of recordings."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from typing import Any

HELP = "list formats, topics and episodes of recordings"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "paths", nargs="+", metavar="PATH",
        help="recordings: .bag / .db3 / .mcap files or ROS 2 bag directories; other directories are searched recursively",
    )  # fmt: skip
    parser.add_argument("--pipeline", metavar="P", help="pipeline TOML (default: auto-detect topics)")
    parser.add_argument("--json", action="store_true", help="print one JSON object (schemas/inspect.schema.json)")
    parser.add_argument(
        "--strict", action="store_true",
        help="treat non-monotonic stamps and warnings (e.g. no action topic) as errors",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from sketchify.episodes import find_recordings, inspect_recording
    from sketchify.episodes.errors import RecordingError
    from sketchify.pipeline import load_pipeline

    pipeline = load_pipeline(args.pipeline)
    if args.strict:
        pipeline = pipeline.replace(source=dataclasses.replace(pipeline.source, strict=True))
    files: list[dict[str, Any]] = []
    for raw in args.paths:
        try:
            recordings = find_recordings([raw])
        except RecordingError as err:
            files.append(_missing(raw, str(err)))
            continue
        if not recordings:
            files.append(_missing(raw, f"{raw}: no recordings (.bag, .db3, .mcap, ROS 2 bag directories) found"))
        files.extend(inspect_recording(p, pipeline) for p in recordings)
    if args.strict:
        for entry in files:
            if entry["error"] is None and entry["warnings"]:
                entry["error"] = entry["warnings"][0]
    failed = [f for f in files if f["error"]]
    if args.json:
        json.dump({"files": files}, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(format_table(files))
    for entry in failed:
        print(f"sketchify inspect: error: {entry['error']}", file=sys.stderr)
    return 1 if failed else 0


def _missing(path: str, error: str) -> dict[str, Any]:
    return {
        "path": path, "format": None, "profile": None, "duration_s": None, "error": error,
        "warnings": [], "topics": [], "image": None, "images": [], "episodes": [],
    }  # fmt: skip


def _fmt_count(n: Any) -> str:
    return "?" if n is None else str(n)


def format_table(files: list[dict[str, Any]]) -> str:
    """The human-readable report: one block per file."""
    lines: list[str] = []
    for entry in files:
        dur = entry["duration_s"]
        head = f"{entry['path']}  [{entry['format'] or '?'}]"
        if dur is not None:
            head += f"  {dur:.2f} s"
        lines.append(head)
        if entry["error"]:
            lines.append(f"  ERROR: {entry['error']}")
        for w in entry["warnings"]:
            lines.append(f"  warning: {w}")
        lr = entry.get("lerobot")
        if lr:  # a LeRobot dataset: its features are listed as topics, its cameras as images
            lines.append(
                f"  LeRobot {lr['codebase_version']}: {lr['fps']:g} fps, {lr['total_episodes']} episodes, "
                f"camera keys: {', '.join(lr['camera_keys']) or 'none'}"
            )
        if entry["topics"]:
            width = max(len(t["name"]) for t in entry["topics"])
            tw = max(len(t["type"]) for t in entry["topics"])
            lines.append("  topics:")
            for t in entry["topics"]:
                lines.append(f"    {t['name']:<{width}}  {t['type']:<{tw}}  {_fmt_count(t['count']):>7}")
        for img in entry["images"]:
            mark = "*" if entry["image"] and img["topic"] == entry["image"]["topic"] else " "
            size = f"{img['width']}x{img['height']}" if img["width"] else "?"
            lines.append(f"  {mark}image {img['topic']}: {img['encoding'] or '?'} {size}")
        if entry["episodes"]:
            lines.append("  episodes:")
            for ep in entry["episodes"]:
                span = (ep["end_ns"] - ep["start_ns"]) / 1e9
                text = f"  \"{ep['instruction']}\"" if ep["instruction"] else ""
                lines.append(
                    f"    {ep['id']}: {ep['frames']} frames, action dim {ep['action_dim']}, {span:.2f} s{text}"
                )
        lines.append("")
    n_bad = sum(1 for f in files if f["error"])
    lines.append(f"{len(files)} recording(s), {n_bad} with errors")
    return "\n".join(lines) + "\n"
