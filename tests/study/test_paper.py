"""The paper's figures the report quotes are the ones in the paper's .tex."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from sketchify.study import paper

# The paper sits beside the design notes (docs/design.md: paper/rt-sketch.tex); not in the repo.
TEX = Path("/work/shared/paper/rt-sketch.tex")
ROWS_I = {"move_near": "Move Near", "pick_from_drawer": "Pick Drawer", "open_drawer": "Drawer Open",
          "close_drawer": "Drawer Close", "knock_over": "Knock", "place_upright": "Upright",
          "h3": "Visual Distractors", "h4": "Language Ambiguity"}
ORDER_I = ("language", "sketch", "image")  # Table I's columns: RT-1, RT-Sketch, RT-1-Goal-Image


def _row(tex: str, label: str, after: str) -> list[tuple[float, ...] | None]:
    """The cells of the table row ``label`` after ``after``: (mean, spread) or (rate,) or None."""
    start = tex.index(after)
    line = next(ln for ln in tex[start:].splitlines() if ln.strip().startswith(label + " &"))
    cells = [c.replace("gray!", "") for c in line.split("&")[1:]]  # shading is no figure
    return [tuple(float(x) for x in re.findall(r"\d+\.\d+", c)) or None for c in cells]


@pytest.mark.skipif(not TEX.exists(), reason="the paper's .tex is not on this machine")
def test_tables_match_the_tex() -> None:
    tex = TEX.read_text()
    for key, label in ROWS_I.items():
        values = _row(tex, label, "Spatial Precision (RMSE in px.)")
        rmse = [paper.TABLE_I_RMSE[key][g] for g in ORDER_I]
        retry = [None if paper.TABLE_I_RETRY[key][g] is None else (paper.TABLE_I_RETRY[key][g],) for g in ORDER_I]
        assert values == rmse + retry, label
    for key, label in (("move_near", "Move Near"), ("open_drawer", "Drawer Open")):
        values = _row(tex, label, "Free-Hand & Line Sketch")
        assert values == [paper.TABLE_II_RMSE[key][s] for s in ("freehand", "line", "color", "sobel")]
    for ratio in ("1.63x", "2.39$-fold", "2.79$-fold"):
        assert ratio in tex
    assert "and 1.5x" in tex
