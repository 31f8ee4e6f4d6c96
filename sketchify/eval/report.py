"""``report.md`` (tables shaped like the paper's Tables I and II, H3 / H4 comparisons, the plots,
the failed episodes) and the summary table printed at the end of a run."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sketchify.atomic import atomic_write_bytes
from sketchify.eval.plots import write_plots

SUITE_TITLES = {
    "h1": "H1: skills with line-sketch goals (paper Table I)",
    "h2": "H2: sketch types (paper Table II)",
    "h3": "H3: distractors added after the goal was made (sketch vs image goals)",
    "h4": "H4: ambiguous language (sketch vs language goals)",
}


def _num(x: float | None, digits: int = 1) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def _ci(band: list[float] | None, digits: int = 1) -> str:
    return "" if band is None else f" [{band[0]:.{digits}f}, {band[1]:.{digits}f}]"


def _cell_rmse(r: dict) -> str:
    return _num(r["rmse_px_mean"]) + _ci(r["rmse_px_ci95"])


def _cell_success(r: dict) -> str:
    return _num(r["success_rate"], 2) + _ci(r["success_ci95"], 2)


def _long_table(rows: list[dict]) -> list[str]:
    out = ["| skill | variant | goal | policy | n | success [95% CI] | RMSE px [95% CI] | median | "
           "final RMSE px [95% CI] | excessive retry [95% CI] | right object [95% CI] | steps | errors |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(
            f"| {r['skill']} | {r['variant']} | {r['goal_style']} | {r['policy']} | {r['n']} | "
            f"{_cell_success(r)} | {_cell_rmse(r)} | {_num(r['rmse_px_median'])} | "
            f"{_num(r['final_rmse_px_mean'])}{_ci(r.get('final_rmse_px_ci95'))} | "
            f"{_num(r['excessive_retry_rate'], 2)}{_ci(r.get('excessive_retry_ci95'), 2)} | "
            f"{_num(r['right_object_rate'], 2)}{_ci(r.get('right_object_ci95'), 2)} | "
            f"{_num(r['steps_mean'], 0)} | {r['errors']} |"
        )
    return out


def _pivot(rows: list[dict], row_key: str, cell: Any, title: str) -> list[str]:
    """Rows by ``row_key`` (plus skill), one column per policy (and goal style where it varies)."""
    def col(r: dict) -> str:
        return r["policy"] if r["goal_style"] in ("none",) else f"{r['policy']} ({r['goal_style']})"

    cols = list(dict.fromkeys(col(r) for r in rows))
    keys = list(dict.fromkeys((r["skill"], r[row_key]) for r in rows))
    out = [f"**{title}**", "", "| skill | " + ("variant | " if row_key == "variant" else "")
           + " | ".join(cols) + " |", "|---|" + ("---|" if row_key == "variant" else "")
           + "---|" * len(cols)]
    for skill, k in keys:
        cells = []
        for c in cols:
            r = next((r for r in rows if (r["skill"], r[row_key]) == (skill, k) and col(r) == c), None)
            cells.append("–" if r is None else cell(r))
        out.append(f"| {skill} | " + (f"{k} | " if row_key == "variant" else "") + " | ".join(cells) + " |")
    return [*out, ""]


def _table_two(rows: list[dict]) -> list[str]:
    """Paper Table II: RMSE per sketch type (rows) and skill (columns)."""
    skills = list(dict.fromkeys(r["skill"] for r in rows))
    kinds = list(dict.fromkeys((r["policy"], r["goal_style"]) for r in rows))
    out = ["**RMSE (px) per sketch type** (baselines read no goal: goal `none`)", "",
           "| policy | goal | " + " | ".join(skills) + " |", "|---|---|" + "---|" * len(skills)]
    for pol, style in kinds:
        cells = []
        for s in skills:
            r = next((r for r in rows if (r["policy"], r["goal_style"], r["skill"]) == (pol, style, s)), None)
            cells.append("–" if r is None else _cell_rmse(r))
        out.append(f"| {pol} | {style} | " + " | ".join(cells) + " |")
    return [*out, ""]


METRIC_NAMES = {"success": "success", "final_rmse_px": "final RMSE px", "rmse_px": "best-frame RMSE px",
                "right_object": "right object", "excessive_retry": "excessive retry"}


def paired_table(rows: list[dict]) -> list[str]:
    """Paired comparisons (``eval.comparisons``): a - b per scenario, mean [95% bootstrap CI]."""
    if not rows:
        return []
    out = ["**Paired on the same scenarios** (a - b per scenario: mean [95% bootstrap interval])", "",
           "| skill | variant | a vs b | metric | n | a | b | a - b [95% CI] | verdict |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lo, hi = r["diff_ci95"]
        out.append(f"| {r['skill']} | {r['variant']} | {r['a']} vs {r['b']} | {METRIC_NAMES[r['metric']]} | "
                   f"{r['n']} | {r['a_mean']:.2f} | {r['b_mean']:.2f} | {r['diff_mean']:+.2f} "
                   f"[{lo:+.2f}, {hi:+.2f}] | {r['verdict']} |")
    return [*out, ""]


def _suite_section(suite: str, rows: list[dict], plots: list[str], paired: list[dict] = ()) -> list[str]:
    out = [f"## {SUITE_TITLES[suite]}", ""]
    out += paired_table([r for r in paired if r["hypothesis"] == suite])
    if suite == "h1":
        out += _pivot(rows, "variant", lambda r: f"{_cell_rmse(r)} / {_num(r['excessive_retry_rate'], 2)}",
                      "Table I: best-frame RMSE px [95% CI] / excessive-retry rate")
        out += _pivot(rows, "variant", _cell_success, "Success rate [95% CI]")
    elif suite == "h2":
        out += _table_two(rows)
    else:
        out += _pivot(rows, "variant", lambda r: f"{_num(r['success_rate'], 2)} / {_num(r['rmse_px_mean'])} / "
                      f"{_num(r['right_object_rate'], 2)}", "success / RMSE px / right-object rate")
    out += ["All figures:", "", *_long_table(rows), ""]
    out += [f"![{p}]({p})" for p in plots if p.startswith(f"plot_{suite}_")]
    return [*out, ""]


def report_markdown(metrics: dict, run: dict, plots: list[str]) -> str:
    summary, episodes = metrics["summary"], metrics["episodes"]
    n = metrics["image_size"]
    failed = [e for e in episodes if e["error"] is not None]
    pols = ", ".join(f"`{p['label']}` ({p['kind']}{', ' + p['path'] if p['path'] else ''})"
                     for p in metrics["policies"])
    lines = [
        f"# sketchify eval: suite {metrics['suite']}, seed {metrics['seed']}", "",
        f"- policies: {pols}",
        f"- {len(episodes)} episodes, {len(failed)} failed; camera frames {n}x{n} px "
        "(RMSE is in these pixels; the policy crops and resizes them itself)",
        f"- wall time {run['wall_s']:.1f} s with {run['workers']} worker(s) on {run['cpu']}"
        + (f"; {run['resumed_episodes']} episodes reused by --resume" if run["resumed_episodes"] else ""),
        "- success: the skill's predicate at the end; RMSE: centroids of what the goal moved, "
        "projected through the camera, goal state vs the best-aligned frame among those where the "
        "moved objects rest released (final: the last frame); excessive retry: more grasps than the expert's plan, or away from the goal and "
        "back; right object: the thing that moved most is one the goal moved (docs/eval.md).",
        "",
    ]
    for suite in dict.fromkeys(r["suite"] for r in summary):
        lines += _suite_section(suite, [r for r in summary if r["suite"] == suite], plots,
                                metrics.get("comparisons", []))
    if failed:
        lines += ["## Failed episodes", "", "| episode | reason |", "|---|---|"]
        lines += [f"| {e['suite']} {e['scenario']} {e['policy']} {e['goal_style']} | "
                  f"{e['error'].replace('|', '/')} |" for e in failed]
        lines.append("")
    lines += ["Rollout strips (goal | goal frame | frames | final; + goal, o achieved centroids): "
              "`strips/<suite>.<scenario>.<policy>.<goal>.png`.", ""]
    return "\n".join(lines)


def write_outputs(out: Path, metrics: dict, run: dict) -> None:
    plots = write_plots(out, metrics["summary"], metrics["image_size"])
    atomic_write_bytes(out / "report.md", report_markdown(metrics, run, plots).encode())


def summary_table(metrics: dict) -> str:
    """Plain-text summary printed at the end of a run."""
    head = ("suite", "skill", "variant", "goal", "policy", "n", "success", "rmse px", "median", "retry", "errors")
    rows = [head]
    for r in metrics["summary"]:
        rows.append((r["suite"], r["skill"], r["variant"], r["goal_style"], r["policy"], str(r["n"]),
                     _num(r["success_rate"], 2), _num(r["rmse_px_mean"]), _num(r["rmse_px_median"]),
                     _num(r["excessive_retry_rate"], 2), str(r["errors"])))
    widths = [max(len(row[i]) for row in rows) for i in range(len(head))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) for row in rows)
