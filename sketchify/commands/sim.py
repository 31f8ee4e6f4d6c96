"""``sketchify sim record | experts | pairs | scenarios``: the PyBullet tabletop."""

from __future__ import annotations

import argparse
import sys

HELP = "PyBullet tabletop: record demonstrations, measure the experts, image/sketch pairs, scenarios"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="sim_command", metavar="SIM_COMMAND", required=True)
    rec = sub.add_parser("record", help="record expert demonstrations as MCAP / ROS 2 / ROS 1 recordings")
    rec.add_argument("--task", required=True, help="a skill name or 'all' (cycles through the six skills)")
    rec.add_argument("--episodes", type=int, required=True, help="number of episodes (seeds) to run")
    rec.add_argument("--out", required=True, help="output directory (one recording per kept episode)")
    rec.add_argument("--format", default="mcap", choices=("mcap", "ros2", "ros1"), help="recording format")
    rec.add_argument("--seed", type=int, default=0, help="first seed; episode i uses seed + i")
    rec.add_argument("--distractors", type=int, default=0, help="extra objects per scene (0-9)")
    rec.add_argument("--image-size", type=int, default=256, help="camera image side in pixels")
    rec.add_argument("--workers", type=int, default=1, help="parallel processes (pybullet is single-threaded)")
    rec.add_argument("--noise", type=float, default=0.0, metavar="M",
                     help="DART noise: std (m) added to the executed position deltas; frames keep the "
                          "expert's clean action, so a policy learns to recover (0: none)")
    rec.add_argument("--noise-rate", type=float, default=0.5,
                     help="fraction of control steps that get --noise")
    rec.add_argument("--false-close", type=float, default=0.0, metavar="FRACTION",
                     help="fraction of episodes whose gripper closes for a few steps on the way to the "
                          "object while the frames are labelled open: recovery from closing too early")
    rec.add_argument("--wide-start", type=float, default=0.0, metavar="FRACTION",
                     help="fraction of episodes whose hand starts anywhere over the counter (seeded), "
                          "not at the scene's start: demonstrations of the way in from everywhere")
    rec.add_argument("--near-start", type=float, default=0.0, metavar="FRACTION",
                     help="fraction of episodes whose hand starts low beside the target, a hand's width "
                          "off (seeded; not with --wide-start's episodes): recovery from a near miss")
    rec.add_argument("--carry-start", type=float, default=0.0, metavar="FRACTION",
                     help="fraction of move_near episodes recorded from the carry on: grasped and lifted "
                          "unrecorded, moved a few steps aside, then carried to the spot and set down "
                          "(seeded; not with --wide-start's or --near-start's episodes)")
    exp = sub.add_parser("experts", help="measure each scripted expert's success rate on seeded scenes")
    exp.add_argument("--episodes", type=int, default=20, help="scenes per skill")
    exp.add_argument("--seed", type=int, default=0, help="first seed")
    exp.add_argument("--tasks", default="all", help="comma-separated skills, or 'all'")
    exp.add_argument("--distractors", type=int, default=0, help="extra objects per scene (0-9)")
    exp.add_argument("--image-size", type=int, default=64, help="camera image side when rendering")
    exp.add_argument("--no-render", action="store_true",
                     help="physics only, no camera frames (the experts read privileged state, not images)")
    exp.add_argument("--workers", type=int, default=1, help="parallel processes")
    pairs = sub.add_parser("pairs", help="goal images with ground-truth line sketches (finetune-gan layout)")
    pairs.add_argument("--episodes", type=int, required=True, help="number of goal images")
    pairs.add_argument("--out", required=True, help="output directory (images/, sketches/)")
    pairs.add_argument("--styles", default="all", help="comma-separated sketch styles, or 'all'")
    pairs.add_argument("--sketches", type=int, default=0, help="sketches per image (0: one per style)")
    pairs.add_argument("--seed", type=int, default=0, help="first seed")
    pairs.add_argument("--distractors", type=int, default=2, help="extra objects per scene (0-9)")
    pairs.add_argument("--image-size", type=int, default=256, help="image side in pixels")
    pairs.add_argument("--randomize", type=float, default=0.0, metavar="FRACTION",
                       help="fraction of scenes rendered with domain randomisation: camera, light, "
                            "textures of every surface and the background, clutter (default 0)")
    scn = sub.add_parser("scenarios", help="write evaluation scenarios (goal image, sketches, states) for inspection")
    scn.add_argument("--out", required=True, help="output directory (one folder per scenario)")
    scn.add_argument("--skill", default="all", help="a skill name, or 'all'")
    scn.add_argument("--variant", default="plain",
                     choices=("plain", "distractors", "ambiguous", "distractors_after", "spatial", "rainbow"),
                     help="scenario variant (the last three: move_near only, for H3 / H4)")
    scn.add_argument("-n", "--count", type=int, default=2, help="scenarios per skill")
    scn.add_argument("--seed", type=int, default=0, help="first scenario seed")
    scn.add_argument("--image-size", type=int, default=128, help="image side in pixels")


def _progress(total: int, desc: str):
    from sketchify.progress import bar

    return bar(total, desc, "ep", enabled=total >= 4)


def _run_record(args: argparse.Namespace) -> int:
    from pathlib import Path

    from sketchify.errors import UsageError
    from sketchify.sim.record import RecordConfig, plan_episodes, record_many

    if args.episodes < 1:
        raise UsageError(f"--episodes {args.episodes}: must be >= 1")
    config = RecordConfig(image_size=args.image_size, fmt=args.format, distractors=args.distractors,
                          noise_m=args.noise, noise_rate=args.noise_rate, false_close=args.false_close,
                          wide_start=args.wide_start, near_start=args.near_start,
                          carry_start=args.carry_start)
    plan = plan_episodes(args.task, args.episodes, args.seed)
    with _progress(len(plan), "sim record") as bar:
        results = record_many(plan, Path(args.out), config, workers=args.workers, progress=bar)
    kept = [r for r in results if r.success]
    for r in results:
        if not r.success:
            print(f"dropped {r.name}: expert failed ({r.steps} steps)", file=sys.stderr)
    print(f"{len(kept)}/{len(results)} episodes succeeded ({100.0 * len(kept) / len(results):.0f}%), "
          f"written to {args.out}")
    return 0 if kept else 1


def _run_experts(args: argparse.Namespace) -> int:
    from sketchify.errors import UsageError
    from sketchify.sim.record import RecordConfig, record_many
    from sketchify.sim.scene import TASKS

    if args.episodes < 1:
        raise UsageError(f"--episodes {args.episodes}: must be >= 1")
    tasks = TASKS if args.tasks == "all" else tuple(t.strip() for t in args.tasks.split(","))
    unknown = [t for t in tasks if t not in TASKS]
    if unknown:
        raise UsageError(f"--tasks: unknown skill {unknown[0]!r} (known: {', '.join(TASKS)})")
    config = RecordConfig(image_size=args.image_size, distractors=args.distractors)
    plan = [(task, args.seed + i) for task in tasks for i in range(args.episodes)]
    with _progress(len(plan), "sim experts") as bar:
        results = record_many(plan, None, config, workers=args.workers, progress=bar, render=not args.no_render)
    print(f"{'skill':<18} {'success':>9} {'rate':>6}  failed seeds")
    worst = 1.0
    for task in tasks:
        rs = [r for r in results if r.task == task]
        ok = sum(r.success for r in rs)
        worst = min(worst, ok / len(rs))
        failed = ",".join(str(r.seed) for r in rs if not r.success) or "-"
        print(f"{task:<18} {ok:>4}/{len(rs):<4} {100.0 * ok / len(rs):>5.0f}%  {failed}")
    # The bar: every expert succeeds on >= 90% of its scenes.
    return 0 if worst >= 0.9 else 1


def _run_pairs(args: argparse.Namespace) -> int:
    from pathlib import Path

    from sketchify.errors import UsageError
    from sketchify.sim.sketches import STYLES, write_pairs

    if not 0.0 <= args.randomize <= 1.0:
        raise UsageError(f"--randomize {args.randomize}: a fraction of the scenes, 0 to 1")
    styles = tuple(STYLES) if args.styles == "all" else tuple(s.strip() for s in args.styles.split(","))
    with _progress(args.episodes, "sim pairs") as bar:
        n = write_pairs(Path(args.out), args.episodes, styles, seed=args.seed, image_size=args.image_size,
                        distractors=args.distractors, sketches=args.sketches, progress=bar,
                        randomize=args.randomize)
    print(f"{n} goal images with sketches written to {args.out}")
    return 0


def _run_scenarios(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from sketchify.errors import UsageError
    from sketchify.io import write_png
    from sketchify.sim.scenarios import MOVE_NEAR_VARIANTS, NAMED_SKILLS, make_scenario
    from sketchify.sim.scene import TASKS

    if args.count < 1:
        raise UsageError(f"--count {args.count}: must be >= 1")
    if args.skill == "all":
        skills = [s for s in TASKS if (args.variant != "ambiguous" or s in NAMED_SKILLS)
                  and (args.variant not in MOVE_NEAR_VARIANTS or s == "move_near")]
    else:
        skills = [args.skill]
    out = Path(args.out)
    jobs = [(skill, args.seed + i) for skill in skills for i in range(args.count)]
    with _progress(len(jobs), "sim scenarios") as bar:
        for skill, seed in jobs:
            sc = make_scenario(skill, args.variant, seed, args.image_size)
            folder = out / sc.id
            folder.mkdir(parents=True, exist_ok=True)
            write_png(folder / "goal.png", sc.goal_image)
            for style, sketch in sc.sketches.items():
                write_png(folder / f"sketch_{style}.png", sketch)
            _write_text(folder / "scenario.json", json.dumps(sc.to_json(), indent=1, sort_keys=True) + "\n")
            bar.update(1)
    print(f"{len(jobs)} scenarios written to {out}")
    return 0


def _write_text(path, text: str) -> None:
    from sketchify.atomic import atomic_write_bytes

    atomic_write_bytes(path, text.encode())


def run(args: argparse.Namespace) -> int:
    if args.sim_command == "scenarios":
        return _run_scenarios(args)
    if args.sim_command == "record":
        return _run_record(args)
    if args.sim_command == "experts":
        return _run_experts(args)
    return _run_pairs(args)
