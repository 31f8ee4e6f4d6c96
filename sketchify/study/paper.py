"""The paper's figures the study sits beside (RT-Sketch, sec. IV; paper/rt-sketch.tex).

Real robot, human labels: RMSE in pixels of the authors' camera (centroids keypointed by hand in
the frame a person judged best aligned), excessive retrying counted by people watching, Likert
ratios from 62 labellers. Our figures are the simulator's with automatic metrics, in pixels of
our own frames: the two can be compared in their orderings and ratios, not in their values.
"""

from __future__ import annotations

# Table I (tab:precision_and_failures): RMSE px mean +- spread, and excessive-retry rates, per
# skill for RT-1 (language), RT-Sketch (sketch) and RT-1-Goal-Image (image). None: not run.
TABLE_I_RMSE: dict[str, dict[str, tuple[float, float] | None]] = {
    "move_near": {"language": (5.43, 2.15), "sketch": (3.49, 1.38), "image": (3.89, 1.16)},
    "pick_from_drawer": {"language": (5.69, 2.90), "sketch": (4.77, 2.78), "image": (4.74, 2.01)},
    "open_drawer": {"language": (4.51, 1.55), "sketch": (3.34, 1.08), "image": (4.98, 1.16)},
    "close_drawer": {"language": (2.69, 0.93), "sketch": (3.02, 1.35), "image": (3.71, 1.67)},
    "knock_over": {"language": (7.39, 1.77), "sketch": (5.36, 2.74), "image": (5.63, 2.60)},
    "place_upright": {"language": (7.84, 2.37), "sketch": (5.08, 2.08), "image": (4.18, 1.54)},
    "h3": {"language": None, "sketch": (4.78, 2.17), "image": (7.95, 2.86)},  # visual distractors
    "h4": {"language": (8.03, 2.52), "sketch": (4.45, 1.54), "image": None},  # language ambiguity
}
TABLE_I_RETRY: dict[str, dict[str, float | None]] = {
    "move_near": {"language": 0.00, "sketch": 0.06, "image": 0.33},
    "pick_from_drawer": {"language": 0.00, "sketch": 0.13, "image": 0.20},
    "open_drawer": {"language": 0.00, "sketch": 0.00, "image": 0.07},
    "close_drawer": {"language": 0.00, "sketch": 0.00, "image": 0.07},
    "knock_over": {"language": 0.00, "sketch": 0.13, "image": 0.40},
    "place_upright": {"language": 0.06, "sketch": 0.00, "image": 0.27},
    "h3": {"language": None, "sketch": 0.13, "image": 0.67},
    "h4": {"language": 0.40, "sketch": 0.13, "image": None},
}
# Table II (tab:sketch_specificity_results): RT-Sketch RMSE px per sketch type.
TABLE_II_RMSE: dict[str, dict[str, tuple[float, float]]] = {
    "move_near": {"freehand": (7.21, 2.76), "line": (3.49, 1.38), "color": (3.45, 1.03), "sobel": (3.36, 0.66)},
    "open_drawer": {"freehand": (3.75, 1.63), "line": (3.34, 1.08), "color": (2.48, 0.50), "sobel": (2.13, 0.25)},
}
# Likert ratios of the text (sec. I and IV): H3 sketch over image, H4 sketch over language.
LIKERT_RATIOS = {
    "h3": {"spatial (Q2)": 1.63, "semantic (Q1)": 1.5},
    "h4": {"semantic (Q1)": 2.39, "spatial (Q2)": 2.79},
}
# Scenarios the paper ran per cell (sec. IV): 15 per skill (H1), 5 per sketch type (H2), 15 (H3),
# 15 over the three tiers (H4).
PAPER_CELLS = {"h1": 15, "h2": 5, "h3": 15, "h4": 15}
CLAIMS = {
    "h1": "sketch ~ image ~ language on plain scenes",
    "h2": "free-hand < line ~ colour ~ Sobel",
    "h3": "sketch >> image under visual distractors",
    "h4": "sketch >> language when language is ambiguous",
}
LABEL = "real robot, human labels"
OURS = "simulator, automatic metrics"


def rmse_ratio(cell: str, worse: str, better: str) -> float:
    """The paper's RMSE of ``worse`` over ``better`` in Table I (e.g. H3: image / sketch = 1.66)."""
    a, b = TABLE_I_RMSE[cell][worse], TABLE_I_RMSE[cell][better]
    if a is None or b is None:
        raise KeyError(f"Table I has no {worse} / {better} for {cell}")
    return round(a[0] / b[0], 2)
