"""Errors of the export stage."""

from __future__ import annotations

from sketchify.errors import SketchifyError


class ExportError(SketchifyError):
    """Shards that cannot be exported, or a destination that cannot be written (names the file)."""
