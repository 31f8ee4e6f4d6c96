"""The translator T: pix2pix generators, their checkpoints, and PhotoSketch-exact inference.

Imports are lazy so that ``import sketchify.translate.errors`` (and ``sketchify --help``) does
not pull in torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Translator": "sketchify.translate.translator",
    "DEFAULT_CHECKPOINT": "sketchify.translate.translator",
    "TranslatorError": "sketchify.translate.errors",
    "GeneratorConfig": "sketchify.translate.generators",
    "build_generator": "sketchify.translate.generators",
    "norm_layer": "sketchify.translate.generators",
    "PreprocessConfig": "sketchify.translate.checkpoints",
    "TranslatorCheckpoint": "sketchify.translate.checkpoints",
    "load_translator": "sketchify.translate.checkpoints",
    "save_translator": "sketchify.translate.checkpoints",
    "export_translator": "sketchify.translate.checkpoints",
    "resize_bicubic": "sketchify.translate.resample",
    "Backend": "sketchify.translate.backends",
    "load_backend": "sketchify.translate.backends",
    "TranslateFiles": "sketchify.translate.files",
    "translate_files": "sketchify.translate.files",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'sketchify.translate' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
