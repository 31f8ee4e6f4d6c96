"""Errors of the study."""

from __future__ import annotations

from sketchify.errors import SketchifyError


class StudyError(SketchifyError):
    """A study stage failed or an input cannot be used (the message names which and why)."""
