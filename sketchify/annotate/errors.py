"""Errors of the sketching interface."""

from __future__ import annotations

from sketchify.errors import SketchifyError


class AnnotateError(SketchifyError):
    """An image that cannot be listed, or an output folder that cannot be written (names the file)."""
