"""Export: sketch-goal shards -> other dataset formats (LeRobot v3.0)."""

from sketchify.export.errors import ExportError
from sketchify.export.lerobot import ExportConfig, ExportSummary, export_lerobot

__all__ = ["ExportConfig", "ExportError", "ExportSummary", "export_lerobot"]
