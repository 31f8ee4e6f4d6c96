"""The relabel package's one exception class."""

from __future__ import annotations

from sketchify.errors import SketchifyError


class RelabelError(SketchifyError):
    """The relabel job cannot start or had to stop (the message names the file)."""
