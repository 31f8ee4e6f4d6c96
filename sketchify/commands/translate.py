"""``sketchify translate IMAGE... --out DIR``: line sketches with the translator T.

Writes ``DIR/<input stem>.png`` (8-bit gray, the input's size) per input, atomically, each with a
``tEXt`` chunk ``sketchify`` naming what made it (translator sha256, precision, generator,
preprocessing and, for ``fast``, which kernels ran the trunk: everything besides the image that
decides its bytes). An image that cannot be
read is reported on one line naming it and in ``DIR/failures.jsonl``; the others are still
translated and the exit code is 3.
``--resume`` skips inputs whose sketch is there with the same ``sketchify`` text, so a run cut
short finishes with the bytes one uninterrupted run writes, and a sketch made by another
translator or precision is made again.
``--export OUT.safetensors`` converts ``--translator`` (ours, PhotoSketch's ``latest_net_G.pth``
or a pix2pix generator) to our checkpoint format.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sketchify.translate.precisions import PRECISIONS

HELP = "images -> line sketches with the translator T (pix2pix / PhotoSketch)"
FAST_EXIT = True  # every sketch is fsynced when run returns; no children (see cli.py)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".ppm", ".webp", ".tif", ".tiff")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "images", nargs="*", metavar="IMAGE", help="image files, or directories of them"
    )
    parser.add_argument("--out", metavar="DIR", help="where to write <stem>.png sketches")
    parser.add_argument(
        "--translator",
        metavar="CKPT",
        default=None,
        help="translator checkpoint: ours (.safetensors), PhotoSketch's latest_net_G.pth or a "
        "pix2pix generator .pth (default: the bundled one)",
    )
    parser.add_argument(
        "--precision",
        choices=PRECISIONS,
        default="auto",
        help="fp32: exact, conv for conv as PhotoSketch; fast: fp32 with Winograd F(8x8,3x3) "
        "convs (within a gray level of fp32); auto: bf16 on CUDA and on CPUs with "
        "AMX/AVX512-BF16, else fast -- the decision relabel, finetune-gan and train-policy make "
        "(default auto)",
    )
    parser.add_argument(
        "--resize",
        choices=("bicubic", "bicubic-pillow12"),
        default=None,
        help="PIL-exact bicubic resampling as Pillow >= 13 runs it, or as Pillow 4-12 do "
        "(PhotoSketch pins 5.0.0); they differ only for strong vertical shrinks "
        "(default: the checkpoint's, bicubic)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="skip inputs whose sketch in --out was made by this same translator, precision and "
        "preprocessing (read from the sketch's PNG text); others are made again",
    )
    parser.add_argument("--batch-size", type=int, default=8, help="images per batch (default 8)")
    parser.add_argument(
        "--threads", type=int, default=None, help="torch CPU threads (default: all cores)"
    )
    parser.add_argument(
        "--device", default="cpu", help="torch device, e.g. cpu or cuda (default cpu)"
    )
    parser.add_argument(
        "--export",
        metavar="OUT.safetensors",
        default=None,
        help="write --translator converted to a sketchify .safetensors checkpoint",
    )


def run(args: argparse.Namespace) -> int:
    from sketchify.errors import UsageError

    if args.batch_size < 1:
        raise UsageError(f"--batch-size {args.batch_size}: must be at least 1")
    if args.threads is not None and args.threads < 1:
        raise UsageError(f"--threads {args.threads}: must be at least 1")
    if args.export:
        if not args.translator:
            raise UsageError("--export needs --translator IN (the checkpoint to convert)")
        _export(args.translator, args.export)
        if not args.images:
            return 0
    if not args.images:
        raise UsageError("no IMAGE given")
    if not args.out:
        raise UsageError("--out DIR is required to translate images")
    return _translate(args)


def _export(src: str, out: str) -> None:
    from sketchify.translate.checkpoints import export_translator, load_translator

    path = export_translator(src, out)
    ckpt = load_translator(path)
    g = ckpt.generator
    print(
        f"{path}: {g.arch}, ngf {g.ngf}, norm {g.norm}, {g.input_nc}->{g.output_nc} channels "
        f"(sha256 {ckpt.sha256[:12]})"
    )


def _expand(inputs: list[str]) -> tuple[list[Path], list[tuple[str, str]]]:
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


def _read_rgb(path: Path):
    """uint8 (H, W, 3) RGB, EXIF orientation ignored (PIL, hence PhotoSketch, ignores it too)."""
    import cv2
    import numpy as np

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


PNG_KEY = b"sketchify"
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _made_by(translator) -> str:
    """The sketches' provenance, as compact sorted JSON: what besides the image decides them."""
    import json

    cfg = translator.config
    record = {
        "translator_sha256": translator.sha256,
        "precision": translator.precision,
        "generator": cfg["generator"],
        "preprocess": cfg["preprocess"],
    }
    if translator.precision == "fast":  # engine, native trunk or torch: they round differently
        record["kernels"] = translator.kernels
    return json.dumps(record, sort_keys=True, separators=(",", ":"))


def _png_with_text(png: bytes, text: str) -> bytes:
    """``png`` with a tEXt chunk (PNG_KEY, text) right after its IHDR chunk."""
    from zlib import crc32

    body = b"tEXt" + PNG_KEY + b"\0" + text.encode("latin-1")
    chunk = (len(body) - 4).to_bytes(4, "big") + body + crc32(body).to_bytes(4, "big")
    ihdr_end = len(_PNG_SIGNATURE) + 8 + int.from_bytes(png[8:12], "big") + 4
    return png[:ihdr_end] + chunk + png[ihdr_end:]


def _png_text(path: Path) -> str | None:
    """The PNG_KEY text of the PNG at ``path`` (its chunks before the image data), or None."""
    try:
        data = path.read_bytes()
    except OSError:
        return None
    if not data.startswith(_PNG_SIGNATURE):
        return None
    at = len(_PNG_SIGNATURE)
    while at + 8 <= len(data):
        length, kind = int.from_bytes(data[at : at + 4], "big"), data[at + 4 : at + 8]
        if kind in (b"IDAT", b"IEND"):
            return None
        body = data[at + 8 : at + 8 + length]
        if kind == b"tEXt" and body.startswith(PNG_KEY + b"\0"):
            return body[len(PNG_KEY) + 1 :].decode("latin-1")
        at += 12 + length
    return None


def _write_png(path: Path, gray, text: str) -> None:
    import cv2

    from sketchify.atomic import atomic_write_bytes

    ok, buf = cv2.imencode(".png", gray)
    if not ok:
        raise OSError(f"{path}: PNG encoding failed")
    atomic_write_bytes(path, _png_with_text(buf.tobytes(), text))


def _translate(args: argparse.Namespace) -> int:
    from concurrent.futures import ThreadPoolExecutor

    from sketchify.progress import bar as progress_bar
    from sketchify.translate.digest import hash_ahead

    files, failed = _expand(args.images)
    # decoding the next batch and encoding the last one overlap the network's forward (cv2
    # releases the GIL), so no core idles while the main thread reads or writes files; the
    # image libraries' import (~0.2 s) overlaps loading T
    with ThreadPoolExecutor(1, thread_name_prefix="translate-io") as io:
        if args.translator:  # the bundled one is small; a bad path: hash_ahead leaves it to T's load
            io.submit(hash_ahead, args.translator)  # while the main thread imports: loading takes it
        io.submit(_import_image_io)
        translator = _load(args)
        out_dir = Path(args.out)
        out_dir.mkdir(parents=True, exist_ok=True)
        made_by = _made_by(translator)
        for item, reason in failed:
            _report(item, reason)
        items = _items(files)
        done = _already_done(out_dir, items, made_by) if args.resume else set()
        todo = [item for item in items if item[1] is not None or item[0] not in done]
        batches = [todo[k : k + args.batch_size] for k in range(0, len(todo), args.batch_size)]
        written = 0
        bar = progress_bar(len(files), "translate", "img")
        bar.update(len(done))
        pending = io.submit(_read_batch, batches[0]) if batches else None
        writing = None
        for k in range(len(batches)):
            paths, images, errors = pending.result()
            pending = io.submit(_read_batch, batches[k + 1]) if k + 1 < len(batches) else None
            for path, reason in errors:
                failed.append((str(path), reason))
                _report(path, reason)
            bar.update(len(errors))
            sketches = translator.translate(images)
            if writing is not None:
                bar.update(writing.result())
            writing = io.submit(_write_batch, out_dir, paths, sketches, made_by)
            written += len(paths)
        if writing is not None:
            bar.update(writing.result())
    bar.close()
    _write_failures(out_dir, failed)
    kept = f", {len(done)} already there" if done else ""
    ran = translator.precision
    if ran == "fast":
        ran += ", " + _KERNELS.get(translator.kernels, translator.kernels)
    print(
        f"{out_dir}: {written} sketches{kept} ({ran}, translator {translator.sha256[:12]})"
        + (f"; {len(failed)} inputs failed" if failed else "")
    )
    return 3 if failed else 0


_KERNELS = {"engine": "native engine", "native": "native trunk", "torch": "torch kernels"}


def _load(args: argparse.Namespace):
    """T without torch where the engine runs it (``fast`` on CPU, our ResNet checkpoints: the
    same bits, ~1 s less start-up), else ``Translator``."""
    from sketchify.translate.backends.engine import NativeTranslator

    how = {"precision": args.precision, "device": args.device, "batch_size": args.batch_size,
           "num_threads": args.threads, "resize": args.resize}  # fmt: skip
    lite = NativeTranslator.load(args.translator, **how)
    if lite is not None:
        return lite
    from sketchify.translate.translator import Translator

    return Translator.load(args.translator, **how)


def _import_image_io() -> None:
    import sketchify.episodes.images  # noqa: F401  (and cv2 with it)


def _write_failures(out_dir: Path, failed: list[tuple[str, str]]) -> None:
    """``failures.jsonl``, a line per input that failed (``{"path", "reason"}``, in input order),
    atomically; a run without failures removes the one an earlier run left."""
    import json

    from sketchify.atomic import atomic_write_bytes

    path = out_dir / "failures.jsonl"
    if not failed:
        path.unlink(missing_ok=True)
        return
    lines = [json.dumps({"path": str(p), "reason": r}) + "\n" for p, r in failed]
    atomic_write_bytes(path, "".join(lines).encode())


def _already_done(out_dir: Path, items: list[tuple[Path, str | None]], made_by: str) -> set[Path]:
    """Inputs whose sketch is in ``out_dir`` with this provenance (never a clashing name)."""
    return {
        path
        for path, taken in items
        if taken is None and _png_text(out_dir / _sketch_name(path)) == made_by
    }


def _sketch_name(path: Path) -> str:
    """The name of an input's sketch in --out."""
    return path.stem + ".png"


def _items(files: list[Path]) -> list[tuple[Path, str | None]]:
    """Each input with the reason it cannot be written (its output name is taken by an earlier
    input) or None; decided up front over all inputs (skipped ones too), so background reading
    keeps the order and a resumed run refuses the same names."""
    seen: dict[str, Path] = {}
    items: list[tuple[Path, str | None]] = []
    for path in files:
        name = _sketch_name(path)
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
            images.append(_read_rgb(path))
        except Exception as err:  # any decode failure: one line for this input, go on
            errors.append((path, str(err)))
            continue
        paths.append(path)
    return paths, images, errors


def _write_batch(out_dir: Path, paths: list[Path], sketches, made_by: str) -> int:
    for path, sketch in zip(paths, sketches, strict=True):
        _write_png(out_dir / _sketch_name(path), sketch, made_by)
    return len(paths)


def _report(path: object, reason: str) -> None:
    print(f"sketchify translate: error: {path}: {reason}", file=sys.stderr)
