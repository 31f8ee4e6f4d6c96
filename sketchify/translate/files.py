"""Image files -> a folder of sketch PNGs: what ``sketchify translate`` does, callable from Python.

Writes ``OUT/<input stem>.png`` (8-bit gray, the input's size) per input, atomically, each with a
``tEXt`` chunk ``sketchify`` naming what made it (``backends.describe``: translator sha256,
precision, generator, preprocessing and, for ``fast``, which kernels ran: everything besides the
image that decides its bytes). An image that cannot be read is reported (``on_error``) and
listed in ``OUT/failures.jsonl``; the others are still translated. ``resume`` skips inputs whose
sketch is there with the same ``sketchify`` text, so a run cut short finishes with the bytes one
uninterrupted run writes, and a sketch made by another translator or precision is made again.

    from sketchify.translate.files import TranslateFiles, translate_files
    result = translate_files(TranslateFiles(inputs=("photos/",), out="sketches"))
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sketchify.io import png_text, write_json_lines, write_png
from sketchify.translate.backends import BACKENDS, Backend, describe, load_backend
from sketchify.translate.errors import TranslatorError

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".ppm", ".webp", ".tif", ".tiff")
PNG_KEY = b"sketchify"
FAILURES = "failures.jsonl"

OnError = Callable[[str, str], None]  # (input, one-line reason)


@dataclass(frozen=True)
class TranslateFiles:
    """One translate run: which images, where to, and how T runs."""

    inputs: tuple[str, ...]  # image files, or directories of them (their images, sorted)
    out: str
    translator: str | None = None  # checkpoint; None: the bundled one
    precision: str = "auto"
    backend: str = "auto"  # backends.BACKENDS
    resize: str | None = None  # None: the checkpoint's
    resume: bool = False
    batch_size: int = 8
    threads: int | None = None  # None: all usable cores
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise TranslatorError(f"batch_size {self.batch_size}: must be at least 1")
        if self.threads is not None and self.threads < 1:
            raise TranslatorError(f"threads {self.threads}: must be at least 1")
        if self.backend not in BACKENDS:
            raise TranslatorError(f"backend must be one of {', '.join(BACKENDS)}, not {self.backend!r}")


@dataclass(frozen=True)
class TranslateResult:
    out: Path
    written: int  # sketches made by this run
    kept: int  # sketches already there with this provenance (``resume``)
    failed: tuple[tuple[str, str], ...] = field(default=())  # (input, reason), in input order
    precision: str = ""
    kernels: str = ""
    sha256: str = ""


def translate_files(run: TranslateFiles, on_error: OnError | None = None,
                    progress: bool = True) -> TranslateResult:  # fmt: skip
    """Translate ``run.inputs`` into ``run.out`` (module docstring); ``on_error`` hears each
    input that fails as it fails, ``progress`` draws a bar on stderr."""
    from sketchify.progress import bar as progress_bar
    from sketchify.translate.digest import hash_ahead

    report = on_error or (lambda _item, _reason: None)
    files, failed = expand(run.inputs)
    # decoding the next batch and encoding the last one overlap the network's forward (cv2
    # releases the GIL), so no core idles while the main thread reads or writes files; the
    # image libraries' import (~0.2 s) overlaps loading T
    with ThreadPoolExecutor(1, thread_name_prefix="translate-io") as io:
        if run.translator:  # the bundled one is small; a bad path: hash_ahead leaves it to T's load
            io.submit(hash_ahead, run.translator)  # while the main thread imports: loading takes it
        io.submit(_import_image_io)
        translator = load_backend(run.backend, run.translator, precision=run.precision,
                                  device=run.device, batch_size=run.batch_size,
                                  num_threads=run.threads, resize=run.resize)  # fmt: skip
        out_dir = Path(run.out)
        out_dir.mkdir(parents=True, exist_ok=True)
        made_by = made_by_text(translator)
        for item, reason in failed:
            report(item, reason)
        items = _items(files)
        done = _already_done(out_dir, items, made_by) if run.resume else set()
        todo = [item for item in items if item[1] is not None or item[0] not in done]
        size = run.batch_size
        batches = [todo[k : k + size] for k in range(0, len(todo), size)]
        written = 0
        bar = progress_bar(len(files), "translate", "img", enabled=progress)
        bar.update(len(done))
        pending = io.submit(_read_batch, batches[0]) if batches else None
        writing = None
        for k in range(len(batches)):
            paths, images, errors = pending.result()
            pending = io.submit(_read_batch, batches[k + 1]) if k + 1 < len(batches) else None
            for path, reason in errors:
                failed.append((str(path), reason))
                report(str(path), reason)
            bar.update(len(errors))
            sketches = translator.translate(images)
            if writing is not None:
                bar.update(writing.result())
            writing = io.submit(_write_batch, out_dir, paths, sketches, made_by)
            written += len(paths)
        if writing is not None:
            bar.update(writing.result())
    bar.close()
    write_failures(out_dir, failed)
    return TranslateResult(out_dir, written, len(done), tuple(failed), translator.precision,
                           translator.kernels, translator.sha256)  # fmt: skip


def made_by_text(translator: Backend) -> str:
    """The sketches' provenance (``backends.describe``) as compact sorted JSON."""
    return json.dumps(describe(translator), sort_keys=True, separators=(",", ":"))


def sketch_provenance(path: str | Path) -> str | None:
    """The ``sketchify`` text of a sketch PNG (what made it), or None."""
    return png_text(path, PNG_KEY)


def expand(inputs: Sequence[str]) -> tuple[list[Path], list[tuple[str, str]]]:
    """Files in order given (directories: their images, sorted); missing ones are failures."""
    files: list[Path] = []
    failed: list[tuple[str, str]] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            files += sorted(
                f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES and f.is_file()
            )
        elif p.is_file():
            files.append(p)
        else:
            failed.append((item, "no such file"))
    return files, failed


def read_rgb(path: Path) -> np.ndarray:
    """uint8 (H, W, 3) RGB, EXIF orientation ignored (PIL, hence PhotoSketch, ignores it too)."""
    import cv2

    from sketchify.episodes.images import DEFAULT_MAX_PIXELS, probe_size, sniff_format

    data = path.read_bytes()
    if not data:
        raise ValueError("empty file")  # cv2.imdecode would raise a multi-line assertion
    if sniff_format(data) is not None:
        width, height = probe_size(data)
        if width * height > DEFAULT_MAX_PIXELS:
            raise ValueError(
                f"image of {width}x{height} exceeds the {DEFAULT_MAX_PIXELS}-pixel limit"
            )
    flags = cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if bgr is None:
        raise ValueError("not a readable image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def write_failures(out_dir: Path, failed: Sequence[tuple[str, str]]) -> None:
    """``failures.jsonl``, a line per input that failed (``{"path", "reason"}``, in input order),
    atomically; a run without failures removes the one an earlier run left."""
    path = out_dir / FAILURES
    if not failed:
        path.unlink(missing_ok=True)
        return
    write_json_lines(path, ({"path": str(p), "reason": r} for p, r in failed))


def _import_image_io() -> None:
    import sketchify.episodes.images  # noqa: F401  (and cv2 with it)


def _already_done(out_dir: Path, items: list[tuple[Path, str | None]], made_by: str) -> set[Path]:
    """Inputs whose sketch is in ``out_dir`` with this provenance (never a clashing name)."""
    return {
        path
        for path, taken in items
        if taken is None and sketch_provenance(out_dir / sketch_name(path)) == made_by
    }


def sketch_name(path: Path) -> str:
    """The name of an input's sketch in the output folder."""
    return path.stem + ".png"


def _items(files: list[Path]) -> list[tuple[Path, str | None]]:
    """Each input with the reason it cannot be written (its output name is taken by an earlier
    input) or None; decided up front over all inputs (skipped ones too), so background reading
    keeps the order and a resumed run refuses the same names."""
    seen: dict[str, Path] = {}
    items: list[tuple[Path, str | None]] = []
    for path in files:
        name = sketch_name(path)
        if name in seen:
            items.append((path, f"output {name} already written for {seen[name]}"))
        else:
            seen[name] = path
            items.append((path, None))
    return items


def _read_batch(items: list[tuple[Path, str | None]]):
    """(paths read, their RGB images, [(path, reason)] for the ones that failed)."""
    paths, images, errors = [], [], []
    for path, taken in items:
        try:
            if taken is not None:
                raise ValueError(taken)
            images.append(read_rgb(path))
        except Exception as err:  # any decode failure: one line for this input, go on
            errors.append((path, str(err)))
            continue
        paths.append(path)
    return paths, images, errors


def _write_batch(out_dir: Path, paths: list[Path], sketches, made_by: str) -> int:
    for path, sketch in zip(paths, sketches, strict=True):
        write_png(out_dir / sketch_name(path), sketch, text=(PNG_KEY, made_by))
    return len(paths)
