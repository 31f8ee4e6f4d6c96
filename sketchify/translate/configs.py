"""The translator's configs, torch-free: what a checkpoint's header says, read without torch.

``GeneratorConfig`` and ``PreprocessConfig`` live here (re-exported by ``generators`` and
``checkpoints``) so that a process that only needs to *describe* T -- relabel's main process
writing the manifest, a relabel job none of whose goals needs T -- reads the safetensors header
(``read_metadata``) and never imports torch (about 3 s of CPU on a 2-core AVX2 EPYC).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, TypedDict

from sketchify.translate.errors import TranslatorError

# The translator shipped in the package (named here, where nothing imports torch).
DEFAULT_CHECKPOINT = Path(__file__).parent / "weights" / "default.safetensors"


def _strict(cls: Any, data: Mapping[str, Any], what: str) -> Any:
    """``cls(**data)``, an unknown key an error that quotes it."""
    unknown = sorted(set(data) - {f.name for f in fields(cls)})
    if unknown:
        raise TranslatorError(f"unknown {what} {unknown[0]!r}")
    return cls(**data)

class GeneratorDict(TypedDict):
    """``GeneratorConfig`` as outputs record it (``to_dict``)."""

    arch: str
    ngf: int
    norm: str
    input_nc: int
    output_nc: int
    use_dropout: bool


class PreprocessDict(TypedDict):
    load_size: int
    resize: str


class InferenceDict(TypedDict):
    """What ran the network: the resolved precision (never ``auto``) and the device."""

    precision: str
    device: str


class _TranslatorConfigBase(TypedDict):
    kind: str  # "translator"
    generator: GeneratorDict
    preprocess: PreprocessDict
    training: dict[str, Any]  # free-form: finetune-gan's or distill's run config


class TranslatorConfig(_TranslatorConfigBase, total=False):
    """A translator's config as the manifest, checkpoints and metrics record it;
    ``inference`` where a loaded translator reports it (``Translator.config``)."""

    inference: InferenceDict


NORMS = ("batch", "instance", "none")
RESNET_BLOCKS = {"resnet_9blocks": 9, "resnet_6blocks": 6}
UNET_DOWNS = {"unet_256": 8, "unet_128": 7}
ARCHS = (*RESNET_BLOCKS, *UNET_DOWNS)  # generators.GENERATORS builds each
RESIZES = ("bicubic", "bicubic-pillow12")
# safetensors: an 8-byte little-endian header length, then the JSON header.
_MAX_HEADER = 100_000_000


@dataclass(frozen=True)
class GeneratorConfig:
    """What ``build_generator`` needs; stored in every translator checkpoint."""

    arch: str = "resnet_9blocks"
    ngf: int = 64
    norm: str = "batch"
    input_nc: int = 3
    output_nc: int = 1
    use_dropout: bool = False

    def __post_init__(self) -> None:
        if self.arch not in ARCHS:
            raise TranslatorError(
                f"generator arch must be one of {', '.join(ARCHS)}, not {self.arch!r}"
            )
        if self.norm not in NORMS:
            raise TranslatorError(
                f"generator norm must be one of {', '.join(NORMS)}, not {self.norm!r}"
            )
        for name in ("ngf", "input_nc", "output_nc"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise TranslatorError(f"generator {name} must be a positive integer, not {value!r}")
        if not isinstance(self.use_dropout, bool):
            raise TranslatorError(
                f"generator use_dropout must be true or false, not {self.use_dropout!r}"
            )

    def to_dict(self) -> GeneratorDict:
        return GeneratorDict(**asdict(self))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> GeneratorConfig:
        """Strict: an unknown key is an error, quoted."""
        return _strict(cls, data, "generator config key")

    @property
    def n_blocks(self) -> int:
        return RESNET_BLOCKS[self.arch]

    @property
    def num_downs(self) -> int:
        return UNET_DOWNS[self.arch]


@dataclass(frozen=True)
class PreprocessConfig:
    """How an image becomes the generator's input, and its output an image again.

    ``bicubic`` is PIL's ``Image.BICUBIC`` (a = -0.5, support widened when shrinking), which
    PhotoSketch uses both ways; sketchify reimplements it bit for bit (``resample.py``), as
    Pillow >= 13 runs it. ``bicubic-pillow12`` is the same filter with Pillow 4-12's pass order
    (always horizontal first; PhotoSketch pins Pillow 5.0.0); the two differ only where height
    shrinks by more than twice as many pixels as width.
    """

    load_size: int = 256
    resize: str = "bicubic"

    def __post_init__(self) -> None:
        if (
            not isinstance(self.load_size, int)
            or isinstance(self.load_size, bool)
            or self.load_size < 8
        ):
            raise TranslatorError(
                f"preprocess load_size must be an integer >= 8, not {self.load_size!r}"
            )
        if self.resize not in RESIZES:
            raise TranslatorError(
                f"preprocess resize must be one of {RESIZES}, not {self.resize!r}"
            )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PreprocessConfig:
        return _strict(cls, data, "preprocess key")


def translatable(generator: GeneratorConfig, load_size: int) -> str | None:
    """Why ``Translator`` cannot run this generator at this size, or None when it can. One
    place, so the torch-free describer (relabel's header read) and the loader refuse the same."""
    if generator.input_nc != 3:
        return f"generator takes {generator.input_nc} channels; translate feeds RGB (3)"
    if generator.arch.startswith("unet") and load_size % 2**generator.num_downs:
        return (f"{generator.arch} halves its input {generator.num_downs} times; load_size "
                f"{load_size} is not a multiple of {2**generator.num_downs}")
    return None


def read_metadata(path: str | Path) -> dict[str, str] | None:
    """A safetensors file's ``__metadata__`` (None: not a safetensors file, or unreadable; the
    full load then says why)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
            if len(head) != 8:
                return None
            (n,) = struct.unpack("<Q", head)
            if n > _MAX_HEADER:
                return None
            header = json.loads(fh.read(n))
    except (OSError, ValueError):
        return None
    metadata = header.get("__metadata__") if isinstance(header, dict) else None
    return metadata if isinstance(metadata, dict) else None


def is_safetensors(path: str | Path) -> bool:
    """safetensors' layout: an 8-byte header length, then the header's JSON."""
    with open(path, "rb") as fh:
        head = fh.read(9)
    return len(head) == 9 and head[8:9] == b"{"


def parse_header(
    metadata: Mapping[str, str],
) -> tuple[GeneratorConfig, PreprocessConfig, dict[str, Any]]:
    """(generator, preprocess, training) from one of our translators' safetensors metadata.
    Raises KeyError, ValueError, TypeError or TranslatorError where it is not well formed."""
    generator = GeneratorConfig.from_dict(json.loads(metadata["generator"]))
    preprocess = PreprocessConfig.from_dict(json.loads(metadata.get("preprocess", "{}")))
    training = json.loads(metadata.get("training", "{}"))
    return generator, preprocess, training


def translator_config(
    generator: GeneratorConfig, preprocess: PreprocessConfig, training: Mapping[str, Any]
) -> TranslatorConfig:
    """A translator checkpoint's config, as outputs record it (``TranslatorCheckpoint.config``)."""
    return {
        "kind": "translator",
        "generator": generator.to_dict(),
        "preprocess": PreprocessDict(**asdict(preprocess)),
        "training": dict(training),
    }


def describe_checkpoint(path: str | Path) -> TranslatorConfig | None:
    """``TranslatorCheckpoint.config()`` of one of our checkpoints, from its header alone; None
    where only a full load can tell (legacy files, bare weights, bad metadata)."""
    metadata = read_metadata(path)
    if not metadata or metadata.get("kind") != "translator":
        return None
    try:
        return translator_config(*parse_header(metadata))
    except (KeyError, ValueError, TypeError, TranslatorError):
        return None
