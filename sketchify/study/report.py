"""``study.json``, ``report.md``, the paired-difference plot and the strips of typical rollouts.

Everything here is read from the stages' outputs: the eval runs' ``metrics.json`` (their paired
comparisons, ``eval.comparisons``, and summaries) and the policies' checkpoints. Verdicts lead
with success and final RMSE; best-frame RMSE (the paper's metric, taken among frames where the
moved objects rest released) follows, then right object and excessive retry.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from sketchify.atomic import atomic_write_bytes
from sketchify.eval.report import METRIC_NAMES, paired_table
from sketchify.study import paper
from sketchify.study.config import StudyConfig
from sketchify.study.errors import StudyError
from sketchify.study.recipe import GOALS
from sketchify.study.stages import Layout, eval_runs, plan_stages

VERSION = 1
SUITES = ("h1", "h2", "h3", "h4")
TITLES = {
    "h1": "H1: plain scenes, sketch vs image vs language",
    "h2": "H2: sketch types (free-hand, line, colour, Sobel) for the sketch policy",
    "h3": "H3: distractors added after the goal, sketch vs image",
    "h4": "H4: ambiguous language (T1 ambiguous, T2 spatial, T3 rainbow), sketch vs language",
}
PAPER_NAMES = {"language": "RT-1", "sketch": "RT-Sketch", "image": "RT-1-Goal-Image"}
ARM_KEYS = (("success_rate", "success_ci95", 2), ("final_rmse_px_mean", "final_rmse_px_ci95", 1),
            ("rmse_px_mean", "rmse_px_ci95", 1), ("right_object_rate", "right_object_ci95", 2),
            ("excessive_retry_rate", "excessive_retry_ci95", 2))


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _load_metrics(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise StudyError(f"{path}: cannot read the eval run's metrics: {err}") from err


def _machine(cfg: StudyConfig) -> dict[str, Any]:
    from sketchify.hardware import cpu_model
    from sketchify.pools import usable_cores

    gpu = None
    if cfg.size.recipe.device == "cuda":
        import torch

        gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    return {"cpu": cpu_model(), "cores": usable_cores(), "cpu_count": os.cpu_count(), "gpu": gpu}


def _policies(lay: Layout) -> dict[str, Any]:
    from sketchify.policy.checkpoint import load_policy_checkpoint

    out = {}
    for g in GOALS:
        path = lay.policy(g)
        ckpt = load_policy_checkpoint(path)
        out[g] = {"path": str(path.relative_to(lay.out)), "sha256": _sha256(path), "step": ckpt.step,
                  "data": ckpt.data}
    return out


def _fmt(x: float | None, digits: int, band: list[float] | None = None) -> str:
    if x is None:
        return "–"
    return f"{x:.{digits}f}" + ("" if band is None else f" [{band[0]:.{digits}f}, {band[1]:.{digits}f}]")


VERDICT_METRICS = ("success", "final_rmse_px", "rmse_px")  # the verdict's; the table has all five


def verdict_line(r: dict[str, Any]) -> str:
    """"success: sketch > image, +0.25 [+0.10, +0.40], excludes 0": the ordering measured, the
    paired difference a - b with its interval, and whether the interval excludes 0."""
    lo, hi = r["diff_ci95"]
    digits, unit = (1, " px") if "rmse" in r["metric"] else (2, "")
    op = r["verdict"].split(" (")[0]
    return (f"{METRIC_NAMES[r['metric']]}: {op}, {r['diff_mean']:+.{digits}f}{unit} "
            f"[{lo:+.{digits}f}, {hi:+.{digits}f}], {'excludes' if r['excludes_zero'] else 'includes'} 0")


def _verdicts(rows: list[dict[str, Any]]) -> list[str]:
    """One line per (skill, variant, pair): success, final RMSE, then best-frame RMSE (the
    paper's stand-in), each with its paired interval."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        if r["metric"] in VERDICT_METRICS:
            groups.setdefault((r["skill"], r["variant"], r["a"], r["b"]), []).append(r)
    return [f"**{skill} / {variant}, {a} vs {b}** (n = {rs[0]['n']}): "
            + "; ".join(verdict_line(r) for r in sorted(rs, key=lambda r: VERDICT_METRICS.index(r["metric"])))
            for (skill, variant, a, b), rs in groups.items()]


def _arm_rows(summary: list[dict]) -> list[str]:
    out = ["| skill | variant | policy | goal | n | success [95% CI] | final RMSE px [95% CI] | "
           "best-frame RMSE px [95% CI] | right object [95% CI] | excessive retry [95% CI] |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for r in summary:
        cells = [_fmt(r.get(v), d, r.get(c)) for v, c, d in ARM_KEYS]
        out.append(f"| {r['skill']} | {r['variant']} | {r['policy']} | {r['goal_style']} | {r['n']} | "
                   + " | ".join(cells) + " |")
    return out


def _paper_section(suite: str, summary: list[dict], skills: list[str]) -> list[str]:
    """The paper's figures next to ours (labelled: real robot with human labels vs simulator with
    automatic metrics; our RMSE is in our frames' pixels, the paper's in its camera's)."""
    ours = {(r["skill"], r["variant"], r["policy"], r["goal_style"]): r for r in summary}
    out = [f"**Beside the paper** (paper: {paper.LABEL}; ours: {paper.OURS}; RMSE px of different "
           "cameras: compare orderings and ratios, not values)", ""]
    if suite == "h1":
        out += ["| skill | policy | paper RMSE px | ours best-frame RMSE px | paper excessive retry | "
                "ours excessive retry |", "|---|---|---|---|---|---|"]
        for skill in skills:
            for g in GOALS:
                p_rmse, p_retry = paper.TABLE_I_RMSE[skill][g], paper.TABLE_I_RETRY[skill][g]
                r = ours.get((skill, "plain", g, {"sketch": "line"}.get(g, g)))
                out.append(f"| {skill} | {g} ({PAPER_NAMES[g]}) | "
                           f"{'–' if p_rmse is None else f'{p_rmse[0]:.2f} ± {p_rmse[1]:.2f}'} | "
                           f"{_fmt(r and r['rmse_px_mean'], 1, r and r['rmse_px_ci95'])} | "
                           f"{_fmt(p_retry, 2)} | "
                           f"{_fmt(r and r['excessive_retry_rate'], 2, r and r['excessive_retry_ci95'])} |")
    elif suite == "h2":
        styles = ("freehand", "line", "color", "sobel")
        out += ["| skill | sketch type | paper RMSE px | ours best-frame RMSE px | ours success |",
                "|---|---|---|---|---|"]
        for skill in skills:
            for s in styles:
                p = paper.TABLE_II_RMSE.get(skill, {}).get(s)
                r = ours.get((skill, "plain", "sketch", s))
                out.append(f"| {skill} | {s} | {'–' if p is None else f'{p[0]:.2f} ± {p[1]:.2f}'} | "
                           f"{_fmt(r and r['rmse_px_mean'], 1, r and r['rmse_px_ci95'])} | "
                           f"{_fmt(r and r['success_rate'], 2, r and r['success_ci95'])} |")
    else:
        rival = "image" if suite == "h3" else "language"
        p_s, p_r = paper.TABLE_I_RMSE[suite]["sketch"], paper.TABLE_I_RMSE[suite][rival]
        out += [f"- paper: RMSE {PAPER_NAMES['sketch']} {p_s[0]:.2f} ± {p_s[1]:.2f} px vs {PAPER_NAMES[rival]} "
                f"{p_r[0]:.2f} ± {p_r[1]:.2f} px ({rival} / sketch = {paper.rmse_ratio(suite, rival, 'sketch'):.2f}); "
                f"excessive retry {paper.TABLE_I_RETRY[suite]['sketch']:.2f} vs {paper.TABLE_I_RETRY[suite][rival]:.2f}; "
                "Likert, sketch over " + rival + ": "
                + ", ".join(f"{k} {v:.2f}x" for k, v in paper.LIKERT_RATIOS[suite].items())]
        for (skill, variant, pol, _), r in ours.items():
            if pol != "sketch":
                continue
            o = next((x for k, x in ours.items() if k[:3] == (skill, variant, rival)), None)
            if o is None:
                continue
            out.append(f"- ours, {skill} / {variant}: final RMSE {rival} / sketch = "
                       f"{_ratio(o['final_rmse_px_mean'], r['final_rmse_px_mean'])}, best-frame RMSE "
                       f"{rival} / sketch = {_ratio(o['rmse_px_mean'], r['rmse_px_mean'])}; success "
                       f"sketch / {rival} = {_ratio(r['success_rate'], o['success_rate'])}; right object "
                       f"(Q1's stand-in) sketch / {rival} = {_ratio(r['right_object_rate'], o['right_object_rate'])}; "
                       f"excessive retry {_fmt(r['excessive_retry_rate'], 2)} vs {_fmt(o['excessive_retry_rate'], 2)}")
    return [*out, ""]


def _ratio(a: float | None, b: float | None) -> str:
    if a is None or b is None:
        return "–"
    return "∞" if b == 0 and a > 0 else "–" if b == 0 else f"{a / b:.2f}x"


# -- plots and strips --------------------------------------------------------------------------
def paired_plot(rows: list[dict[str, Any]], metrics: tuple[str, ...] = ("success", "final_rmse_px")) -> bytes:
    """One panel per metric: each comparison's mean paired difference with its 95% interval."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(dict.fromkeys(f"{r['hypothesis'].upper()} {r['skill']}/{r['variant']}: {r['a']} - {r['b']}"
                                for r in rows))
    fig, axes = plt.subplots(1, len(metrics), figsize=(6.5 * len(metrics), 0.35 * len(labels) + 1.6),
                             dpi=110, squeeze=False)
    for ax, metric in zip(axes[0], metrics, strict=True):
        for r in rows:
            if r["metric"] != metric:
                continue
            y = labels.index(f"{r['hypothesis'].upper()} {r['skill']}/{r['variant']}: {r['a']} - {r['b']}")
            lo, hi = r["diff_ci95"]
            colour = "tab:green" if r["better"] == "a" and r["excludes_zero"] else (
                "tab:red" if r["better"] == "b" and r["excludes_zero"] else "tab:gray")
            ax.errorbar(r["diff_mean"], y, xerr=[[r["diff_mean"] - lo], [hi - r["diff_mean"]]], fmt="o",
                        color=colour, capsize=3)
        ax.axvline(0, color="black", lw=0.8)
        ax.set_yticks(range(len(labels)), labels, fontsize=7)
        ax.invert_yaxis()
        ax.set_title(f"{METRIC_NAMES[metric]}: a - b, paired, 95% bootstrap interval", fontsize=9)
        ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def _typical(episodes: list[dict], success: bool) -> dict | None:
    """The episode whose final RMSE is the median among the successes (or the failures)."""
    eps = [e for e in episodes if e["error"] is None and e["success"] == success and e["final_rmse_px"] is not None]
    if not eps:
        return None
    eps.sort(key=lambda e: (e["final_rmse_px"], e["scenario"]))
    return eps[(len(eps) - 1) // 2]


def strip_sheet(eval_dir: Path, episodes: list[dict], arms: list[tuple[str, str]]) -> tuple[np.ndarray, list[str]] | None:
    """A typical success and a typical failure per (policy, goal style) arm, stacked, each under a
    label; None when no strip was written. Returns the image and the strips it shows."""
    import cv2

    rows, shown = [], []
    for policy, style in arms:
        arm_eps = [e for e in episodes if e["policy"] == policy and e["goal_style"] == style]
        for ok in (True, False):
            e = _typical(arm_eps, ok)
            if e is None:
                continue
            name = f"{e['suite']}.{e['scenario']}.{policy}.{style}.png"
            path = eval_dir / "strips" / name
            if not path.exists():
                continue
            img = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if img is None:
                raise StudyError(f"{path}: not a readable strip PNG")
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
            band = np.full((24, img.shape[1], 3), 235, np.uint8)
            text = f"typical {'success' if ok else 'failure'}: {policy} ({style}), {e['scenario']}"
            cv2.putText(band, text, (6, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
            rows.append(np.vstack([band, img]))
            shown.append(str(path))
    if not rows:
        return None
    width = max(r.shape[1] for r in rows)
    rows = [np.hstack([r, np.full((r.shape[0], width - r.shape[1], 3), 255, np.uint8)]) for r in rows]
    return np.vstack(rows), shown


# -- the study's outputs -----------------------------------------------------------------------
def build(cfg: StudyConfig, stages: list[dict[str, Any]]) -> dict[str, Any]:
    """Write ``study.json``, ``report.md``, ``plots/paired.png`` and ``strips/<suite>.png``."""
    from sketchify.sim.sketches import write_png

    lay = Layout(Path(cfg.out))
    evals, comparisons, cells, strips = {}, [], [], {}
    runs = eval_runs(plan_stages(cfg))
    for suite in SUITES:
        run_dir = runs[suite]
        path = run_dir / "metrics.json"
        m = _load_metrics(path)
        rel = str(path.relative_to(lay.out))
        episodes = [e for e in m["episodes"] if e["suite"] == suite]
        failed = sum(e["error"] is not None for e in episodes)
        evals[suite] = {"metrics": rel, "sha256": _sha256(path), "image_size": m["image_size"],
                        "episodes": len(episodes), "failed": failed,
                        "scenarios": len({e["scenario"] for e in episodes})}
        comparisons += [{**r, "metrics": [rel]} for r in m.get("comparisons", []) if r["hypothesis"] == suite]
        cells += [{**r, "metrics": rel} for r in m["summary"] if r["suite"] == suite]
        arms = list(dict.fromkeys((e["policy"], e["goal_style"]) for e in episodes if e["policy"] in GOALS))
        sheet = strip_sheet(run_dir, episodes, arms)
        if sheet is not None:
            name = f"strips/{suite}.png"
            (lay.out / "strips").mkdir(exist_ok=True)
            write_png(lay.out / name, sheet[0])
            strips[suite] = {"sheet": name, "from": [str(Path(s).relative_to(lay.out)) for s in sheet[1]]}
    plots = []
    if comparisons:
        (lay.out / "plots").mkdir(exist_ok=True)
        atomic_write_bytes(lay.out / "plots" / "paired.png", paired_plot(comparisons))
        plots.append("plots/paired.png")
    study = {
        "version": VERSION,
        "config": cfg.to_dict(),
        "machine": _machine(cfg),
        "stages": [{k: s[k] for k in ("stage", "wall_s", "rc", "resumed", "skipped")}
                   | {"minutes": round(s["wall_s"] / 60, 2), "cpu_s": s.get("cpu_s")} for s in stages],
        "total_minutes": round(sum(s["wall_s"] for s in stages) / 60, 2),
        "policies": _policies(lay),
        "evals": evals,
        "comparisons": comparisons,
        "cells": cells,
        "verdicts": {s: _verdicts([r for r in comparisons if r["hypothesis"] == s]) for s in SUITES},
        "paper": {"label": paper.LABEL, "ours": paper.OURS, "claims": paper.CLAIMS,
                  "table_i_rmse_px": paper.TABLE_I_RMSE, "table_i_excessive_retry": paper.TABLE_I_RETRY,
                  "table_ii_rmse_px": paper.TABLE_II_RMSE, "likert_ratios": paper.LIKERT_RATIOS,
                  "cells": paper.PAPER_CELLS},
        "plots": plots,
        "strips": strips,
    }
    text = json.dumps(study, indent=1) + "\n"
    study = json.loads(text)  # what the file holds (lists, not tuples)
    atomic_write_bytes(lay.out / "study.json", text.encode())
    atomic_write_bytes(lay.out / "report.md", report_markdown(study).encode())
    return study


def report_markdown(study: dict[str, Any]) -> str:
    cfg, mach, size = study["config"], study["machine"], study["config"]["size"]
    r = size["recipe"]
    lines = [
        f"# The RT-Sketch study in the simulator (size `{size['name']}`)", "",
        f"- machine: {mach['cpu']}, {mach['cores']} usable core(s)"
        + (f", GPU {mach['gpu']}" if mach["gpu"] else "") + f"; {study['total_minutes']:.1f} min in all "
        "(stages skipped on a resume count the minutes of the run that did them)",
        f"- demonstrations: {r['episodes']} x `{r['task']}` (sim record seeds {r['record_seed']}.."
        f"{r['record_seed'] + r['episodes'] - 1}); one recipe (`sketchify/study/recipe.py`, preset "
        f"`{r['preset']}`, {r['steps']} steps) for the three policies, which differ only in `--goal`",
        f"- held-out scenarios per cell: H1 {size['h1']} per skill, H2 {size['h2']} per sketch type, "
        f"H3 {size['h3']}, H4 {size['h4']} per tier (scenario seeds from {cfg['eval_seed']}; the "
        f"paper ran {study['paper']['cells']['h1']} / {study['paper']['cells']['h2']} / "
        f"{study['paper']['cells']['h3']} / {study['paper']['cells']['h4']})",
        f"- ours: {study['paper']['ours']}; the paper's: {study['paper']['label']}. Verdicts lead with "
        "success and final RMSE; best-frame RMSE (the paper's metric) is taken among the frames where "
        "the moved objects rest released. Every comparison is paired on the same scenarios: the mean "
        "per-scenario difference a - b with its 95% bootstrap interval (docs/study.md).",
        "",
        "| stage | minutes | CPU s | |", "|---|---|---|---|",
        *[f"| {s['stage']} | {s['minutes']:.1f} | {_fmt(s['cpu_s'], 0)} | "
          f"{'skipped (done before)' if s['skipped'] else 'resumed' if s['resumed'] else ''} |"
          for s in study["stages"]],
        "",
        "| policy | checkpoint | step | sha256 |", "|---|---|---|---|",
        *[f"| {g} ({PAPER_NAMES[g]}) | `{p['path']}` | {p['step']} | `{p['sha256'][:12]}` |"
          for g, p in study["policies"].items()],
        "",
    ]
    if study["plots"]:
        lines += ["![paired differences](plots/paired.png)", ""]
    for suite in SUITES:
        e = study["evals"][suite]
        rows = [c for c in study["comparisons"] if c["hypothesis"] == suite]
        cells = [c for c in study["cells"] if c["suite"] == suite]
        skills = list(dict.fromkeys(c["skill"] for c in cells))
        lines += [f"## {TITLES[suite]}", "",
                  f"The paper's claim: {study['paper']['claims'][suite]}. Ours: `{e['metrics']}` "
                  f"({e['scenarios']} scenarios, {e['episodes']} episodes, {e['failed']} failed; "
                  f"frames {e['image_size']}x{e['image_size']} px).", ""]
        lines += ["**Verdicts** (simulator, automatic metrics):", ""]
        lines += [f"- {v}" for v in study["verdicts"][suite]] or ["- no pair of policies ran"]
        lines += ["", *paired_table(rows), "**Per policy**" + (" (baselines: expert, noop, random read no goal):"
                  if suite == "h1" else " (the baselines run in H1 only):"), "",
                  *_arm_rows(cells), "", *_paper_section(suite, cells, skills)]
        plot_dir = str(Path(e["metrics"]).parent)
        lines += [f"![{suite} success]({plot_dir}/plot_{suite}_success.png) "
                  f"![{suite} RMSE]({plot_dir}/plot_{suite}_rmse.png)", ""]
        if suite in study["strips"]:
            lines += [f"Typical success and failure of each policy (goal | goal frame | frames | final): "
                      f"![{suite} strips]({study['strips'][suite]['sheet']})", ""]
    return "\n".join(lines)
