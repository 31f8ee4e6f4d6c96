"""The images to sketch: files, folders of them, or the hindsight goals of relabelled shards.

Every image gets a *name* that is safe as a file name and a URL segment (letters, digits, ``_``
and ``-``): its file stem, sanitized. A sim scenario folder's ``goal.png`` is named after the
scenario (its folder holds ``scenario.json``), since ``eval --goal-style DIR`` matches sketches
by scenario id. A name never ends in ``_<digits>`` (``frame_12`` becomes ``frame-12``), so a sketch
``<name>_NN.png`` always belongs to exactly one image. Stems that collide are prefixed with their
folder's name, and numbered if they still collide.

Each image is decoded once here: one that cannot be read is a failure (path, reason) and the
others are still listed.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from sketchify.episodes.errors import ImageDecodeError
from sketchify.episodes.images import (
    DEFAULT_MAX_PIXELS,
    decode_compressed,
    probe_size,
    sniff_format,
)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
MAX_IMAGE_BYTES = 64 * 1024 * 1024
MAX_NAME = 96
NAME = re.compile(rf"^[A-Za-z0-9_-]{{1,{MAX_NAME}}}$")
_UNSAFE = re.compile(r"[^A-Za-z0-9_-]+")
_NUMBERED_TAIL = re.compile(r"_(\d+)$")
_MEDIA = {"png": "image/png", "jpeg": "image/jpeg"}


@dataclass(frozen=True, eq=False)
class Item:
    """One image to sketch. ``data`` is PNG or JPEG bytes, exactly what the page is served."""

    name: str
    source: str  # the file, or "<shards dir>#<episode key>"
    data: bytes
    width: int
    height: int

    @property
    def media_type(self) -> str:
        return _MEDIA[sniff_format(self.data) or "png"]

    def png_bytes(self) -> bytes:
        """The image as PNG: the bytes themselves when they are PNG, else re-encoded losslessly."""
        if sniff_format(self.data) == "png":
            return self.data
        return encode_png(self.rgb())

    def rgb(self) -> np.ndarray:
        return decode_compressed(self.data)


@dataclass(frozen=True)
class Failure:
    path: str
    reason: str


def safe_name(text: str) -> str:
    """A name made of letters, digits, ``_`` and ``-``, never ending in ``_<digits>``."""
    name = _UNSAFE.sub("-", text).strip("-_")[:MAX_NAME].strip("-_")
    name = _NUMBERED_TAIL.sub(r"-\1", name)
    return name or "image"


def encode_png(rgb: np.ndarray) -> bytes:
    """RGB (or gray) uint8 -> PNG bytes."""
    from sketchify import io

    return io.encode_png(rgb)


# ---------------------------------------------------------------------------------------------
# files and folders


def expand(paths: Iterable[str | Path]) -> list[Path]:
    """Files as given; a folder gives its images and its sim scenario folders' ``goal.png``."""
    out: list[Path] = []
    for raw in paths:
        path = Path(raw)
        if not path.is_dir():
            out.append(path)
            continue
        children = sorted(path.iterdir())
        out += [p for p in children if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
        out += [p / "goal.png" for p in children if _is_scenario(p) and (p / "goal.png").is_file()]
    return out


def _is_scenario(folder: Path) -> bool:
    return folder.is_dir() and (folder / "scenario.json").is_file()


def _base_name(path: Path) -> str:
    if path.stem == "goal" and _is_scenario(path.parent):
        return path.parent.name
    return path.stem


def unique_names(paths: Sequence[Path]) -> list[str]:
    """One safe, distinct name per path (in order), as the module docstring describes."""
    names = [safe_name(_base_name(p)) for p in paths]
    counts = Counter(names)
    names = [
        safe_name(f"{p.parent.name}-{_base_name(p)}") if counts[n] > 1 else n
        for p, n in zip(paths, names, strict=True)
    ]
    taken: set[str] = set()
    out = []
    for name in names:
        candidate, k = name, 2
        while candidate in taken:
            candidate, k = safe_name(f"{name}-{k}"), k + 1
        taken.add(candidate)
        out.append(candidate)
    return out


def _read(path: Path) -> bytes:
    size = path.stat().st_size
    if size > MAX_IMAGE_BYTES:
        raise ImageDecodeError(f"{size} bytes is over the {MAX_IMAGE_BYTES}-byte limit")
    return path.read_bytes()


def _as_item(name: str, source: str, data: bytes) -> Item:
    if not data:
        raise ImageDecodeError("empty file")  # cv2.imdecode would raise a multi-line assertion
    if sniff_format(data) is None:  # another format cv2 reads (bmp, webp, ...): serve it as PNG
        bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ImageDecodeError("cannot be read as an image")
        data = encode_png(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    width, height = probe_size(data)
    if width * height > DEFAULT_MAX_PIXELS:
        raise ImageDecodeError(f"image of {width}x{height} exceeds the {DEFAULT_MAX_PIXELS}-pixel limit")
    decode_compressed(data)  # a truncated file fails here, not in the browser
    return Item(name, source, data, width, height)


def collect_images(paths: Iterable[str | Path]) -> tuple[list[Item], list[Failure]]:
    """(items, failures) of image files and folders; a bad file is a failure, not an error."""
    files = expand(paths)
    items: list[Item] = []
    failures: list[Failure] = []
    for path, name in zip(files, unique_names(files), strict=True):
        try:
            items.append(_as_item(name, str(path), _read(path)))
        except FileNotFoundError:
            failures.append(Failure(str(path), "no such file"))
        except (OSError, ImageDecodeError) as err:
            failures.append(Failure(str(path), str(err) or type(err).__name__))
    return items, failures


# ---------------------------------------------------------------------------------------------
# relabelled shards


def items_from_shards(out: str | Path) -> tuple[list[Item], list[Failure]]:
    """The hindsight goal frame (``<key>.goal.jpg``) of every episode in a relabel output."""
    from sketchify.shards import open_shards

    items: list[Item] = []
    failures: list[Failure] = []
    for sample in open_shards(out):
        source = f"{out}#{sample.key}"
        try:
            items.append(_as_item(safe_name(sample.key), source, sample.goal))
        except ImageDecodeError as err:
            failures.append(Failure(source, f"goal.jpg: {err}"))
    names = [it.name for it in items]
    if len(set(names)) != len(names):  # keys are unique, but sanitizing may merge two
        renamed = unique_names([Path(it.name) for it in items])
        items = [Item(n, it.source, it.data, it.width, it.height) for n, it in zip(renamed, items, strict=True)]
    return items, failures
