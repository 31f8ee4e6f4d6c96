"""Errors of the evaluator."""

from __future__ import annotations

from sketchify.errors import SketchifyError


class EvalError(SketchifyError):
    """An evaluation input that cannot be used, or one episode that failed (the message says why)."""
