"""Bar plots (PNG) of a run's summary with 95% bootstrap intervals: per suite, success rate and
best-frame RMSE by skill (H1), sketch type (H2) or variant (H3, H4), one bar per policy."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from sketchify.atomic import atomic_write_bytes

METRICS = (("success_rate", "success_ci95", "success rate"),
           ("rmse_px_mean", "rmse_px_ci95", "best-frame centroid RMSE (px)"))


def _category(row: dict) -> str:
    if row["suite"] == "h2":
        return f"{row['skill']}\n{row['goal_style']}"
    if row["suite"] in ("h3", "h4"):
        return f"{row['skill']}\n{row['variant']}"
    return row["skill"]


def _merged(rows: list[dict]) -> list[dict]:
    """H2's baselines read no goal: show them at every sketch type of their skill."""
    styles = {}
    for r in rows:
        if r["goal_style"] != "none":
            styles.setdefault(r["skill"], []).append(r["goal_style"])
    out = []
    for r in rows:
        if r["suite"] == "h2" and r["goal_style"] == "none":
            out += [{**r, "goal_style": s} for s in dict.fromkeys(styles.get(r["skill"], ["none"]))]
        else:
            out.append(r)
    return out


def bar_plot(rows: list[dict], value: str, ci: str, ylabel: str, title: str) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = _merged(rows)
    cats = list(dict.fromkeys(_category(r) for r in rows))
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    width = 0.8 / max(1, len(policies))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.3 * len(cats) + 2), 4.2), dpi=110)
    for k, pol in enumerate(policies):
        xs, ys, lo, hi = [], [], [], []
        for i, c in enumerate(cats):
            r = next((r for r in rows if r["policy"] == pol and _category(r) == c), None)
            if r is None or r[value] is None:
                continue
            xs.append(i - 0.4 + width * (k + 0.5))
            ys.append(r[value])
            band = r[ci] or [r[value], r[value]]
            lo.append(r[value] - band[0])
            hi.append(band[1] - r[value])
        bars = ax.bar(xs, ys, width, yerr=[lo, hi], capsize=3, label=pol)
        # Values on the bars: a zero bar (the expert's RMSE) is otherwise invisible.
        ax.bar_label(bars, fmt="%.2f" if value == "success_rate" else "%.1f", fontsize=7,
                     label_type="edge", padding=2)
    ax.set_xticks(np.arange(len(cats)), cats, fontsize=8)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    if value == "success_rate":
        ax.set_ylim(0, 1.12)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def write_plots(out: Path, summary: list[dict], image_size: int) -> list[str]:
    """``plot_<suite>_<metric>.png`` per suite in the summary; returns the file names."""
    names = []
    for suite in dict.fromkeys(r["suite"] for r in summary):
        rows = [r for r in summary if r["suite"] == suite]
        for value, ci, label in METRICS:
            if all(r[value] is None for r in rows):
                continue
            name = f"plot_{suite}_{value.split('_')[0]}.png"
            unit = f" (frames {image_size}x{image_size})" if value.startswith("rmse") else ""
            title = f"{suite.upper()}: {label}{unit}, 95% bootstrap intervals"
            atomic_write_bytes(out / name, bar_plot(rows, value, ci, label, title))
            names.append(name)
    return names
