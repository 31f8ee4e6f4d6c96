"""What runs the translator's network at inference: one small interface, two backends.

- ``torch`` -- ``Translator`` (``translator.py``): every precision, any device; the reference.
  Plain torch when chosen by name (``--backend torch``).
- ``native`` -- ``NativeTranslator`` (``engine.py``): precision ``fast`` on CPU for ResNet
  generators, every layer on the native kernels (``native.py``, C in ``csrc/``), without torch.

``auto`` (the default) takes the fastest that can run: the native engine, else ``Translator``
with the native kernels where they help (the whole network on the engine, or the residual trunk
on them), else plain torch. The ``fast`` ways round differently, so each sketch's provenance
names the one that ran (``describe``'s ``kernels``: ``engine``, ``native`` or ``torch``). Where
the kernels cannot be built, one log line says why and which path runs instead (``native.py``).

Imports are lazy: choosing the native backend never imports torch.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, TypedDict

from sketchify.translate.configs import GeneratorDict, PreprocessDict, TranslatorConfig

if TYPE_CHECKING:  # numpy only for the annotations: ``sketchify --help`` stays light
    import numpy as np

BACKENDS = ("auto", "torch", "native")


class Provenance(TypedDict, total=False):
    """What besides the image decides a sketch's bytes (``kernels`` only for ``fast``)."""

    translator_sha256: str
    precision: str
    generator: GeneratorDict
    preprocess: PreprocessDict
    kernels: str


class Backend(Protocol):
    """A loaded translator: images in, sketches out, and what made them."""

    @property
    def precision(self) -> str:
        """The precision that runs (never ``auto``)."""
        ...

    @property
    def kernels(self) -> str:
        """What runs ``fast``: ``engine``, ``native`` (trunk only) or ``torch``."""
        ...

    @property
    def sha256(self) -> str: ...

    @property
    def config(self) -> TranslatorConfig: ...

    @property
    def load_size(self) -> int: ...

    def translate(self, images: Sequence[np.ndarray]) -> list[np.ndarray]:
        """uint8 (H, W, 3) RGB images (gray and RGBA accepted) -> uint8 (H, W) sketches."""
        ...


def describe(backend: Backend) -> Provenance:
    """The provenance ``sketchify translate`` writes into each sketch (a PNG text chunk)."""
    cfg = backend.config
    record = Provenance(
        translator_sha256=backend.sha256,
        precision=backend.precision,
        generator=cfg["generator"],
        preprocess=cfg["preprocess"],
    )
    if backend.precision == "fast":  # engine, native trunk or torch: they round differently
        record["kernels"] = backend.kernels
    return record


def load_backend(
    backend: str = "auto",
    path: str | Path | None = None,
    *,
    precision: str = "auto",
    device: str = "cpu",
    batch_size: int = 8,
    num_threads: int | None = None,
    resize: str | None = None,
) -> Backend:
    """The translator at ``path`` (None: the bundled one) on ``backend`` (``BACKENDS``).

    ``native`` where it cannot run raises ``TranslatorError`` saying why (never another path);
    ``auto`` falls back as the module docstring says; ``torch`` is plain torch."""
    from sketchify.translate.backends.engine import NativeTranslator
    from sketchify.translate.errors import TranslatorError

    if backend not in BACKENDS:
        raise TranslatorError(f"backend must be one of {', '.join(BACKENDS)}, not {backend!r}")
    how = {"precision": precision, "device": device, "batch_size": batch_size,
           "num_threads": num_threads, "resize": resize}  # fmt: skip
    if backend != "torch":
        lite = NativeTranslator.load(path, **how)
        if lite is not None:
            return lite
        if backend == "native":
            raise TranslatorError(f"--backend native: {_why_not_native(path, precision, device)}")
    from sketchify.translate.translator import Translator

    return Translator.load(path, **how, native_kernels=backend == "auto")


def _why_not_native(path: str | Path | None, precision: str, device: str) -> str:
    """Why ``NativeTranslator.load`` answered None, in one line."""
    from sketchify.hardware import resolve_translator_precision
    from sketchify.translate.backends import native
    from sketchify.translate.backends.toomcook import DEFAULT_TILE

    if str(device) != "cpu":
        return f"runs on the CPU only, not {device}"
    try:
        resolved = resolve_translator_precision(precision, "cpu")
    except ValueError as err:
        return str(err)
    if resolved != "fast":
        return f"runs precision fast only, not {resolved} (--precision fast, or --backend torch)"
    if native.kernels(DEFAULT_TILE) is None:
        return f"native kernels unavailable: {native.unavailable(DEFAULT_TILE)}"
    return (
        f"{path or 'the bundled translator'}: not a ResNet generator the engine runs "
        "(--backend torch runs it)"
    )
