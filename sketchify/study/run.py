"""``run_study``: the stages in order (each skipped when done), then the report."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sketchify.atomic import atomic_write_bytes
from sketchify.study.config import StudyConfig
from sketchify.study.report import build
from sketchify.study.stages import run_stages


def run_study(cfg: StudyConfig, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Run the study into ``cfg.out``; returns ``study.json``'s content."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    # The resolved config first, so that even a study stopped halfway says what it was.
    atomic_write_bytes(out / "config.json", (json.dumps(cfg.to_dict(), indent=1) + "\n").encode())
    stages = run_stages(cfg, log)
    log("== study report")
    return build(cfg, stages)
