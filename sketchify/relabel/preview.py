"""Contact sheet of relabelled shards: one row per episode, to look at what A and T made.

Columns: first frame | goal image | the goal as the policy sees it (the stored sketch.png, with its
kind) | line = T(goal) | colour = T(goal) colourised | Sobel edges of the goal. The last three are
the undistorted variants of ``sketchify.goals.augment.goal_variants``, so a row shows every kind A could
have chosen beside the one it did.

The line and colour columns need the translator T. It is the one given, else the one the manifest
records, else the bundled default. When none can be loaded (and none was asked for), those columns
fall back to the stored sketch where its kind is line or colour, marked "stored", and read "n/a"
otherwise.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from itertools import islice
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from sketchify.errors import SketchifyError
from sketchify.goals.augment import goal_variants
from sketchify.hardware import PRECISIONS
from sketchify.pipeline import AugmentConfig

log = logging.getLogger("sketchify")

COLUMNS = ("first frame", "goal image", "policy goal", "line T(goal)", "colour", "Sobel")
KIND_COLOURS = {  # RGB badges of the policy-goal column
    "line": (40, 40, 40),
    "color": (190, 70, 20),
    "sobel": (30, 110, 170),
    "image": (40, 130, 60),
}
SHEET_BG = (38, 38, 42)
TILE_BG = (70, 70, 76)
HEADER_H = 30
GAP = 6
FONT = cv2.FONT_HERSHEY_SIMPLEX


class PreviewError(SketchifyError):
    """The contact sheet cannot be made (no shards, no samples, unwritable output)."""


@dataclass(frozen=True)
class Row:
    """One episode's tiles, all uint8 (H, W, 3) RGB; None for a column with nothing to show."""

    key: str
    frames: int
    kind: str
    tiles: tuple[np.ndarray | None, ...]  # one per COLUMNS
    notes: tuple[str, ...]  # a small tag per tile ("stored", "n/a"...), "" for none


# ------------------------------------------------------------------------------ rows


def build_rows(
    samples: Sequence[Any],
    sketches: Sequence[np.ndarray | None],
    cfg: AugmentConfig,
) -> list[Row]:
    """A Row per ShardSample; ``sketches[i]`` is T(goal) of sample i (None: no translator)."""
    rows = []
    for sample, sketch in zip(samples, sketches, strict=True):
        try:
            rows.append(_row(sample, sketch, cfg))
        except SketchifyError as err:  # an image member that does not decode
            raise PreviewError(f"sample {sample.key!r}: {err}") from err
    return rows


def _row(sample: Any, sketch: np.ndarray | None, cfg: AugmentConfig) -> Row:
    goal = sample.goal_rgb()
    stored = sample.sketch_rgb()
    kind = str(sample.meta.get("goal", {}).get("kind", "?"))
    variants = goal_variants(goal, sketch, cfg)
    notes = ["", "", kind, "", "", ""]
    line, colour = variants.get("line"), variants.get("color")
    if sketch is None:  # no translator: show the stored sketch in its own column, if it fits one
        line = stored if kind == "line" else None
        colour = stored if kind == "color" else None
        notes[3] = "stored" if line is not None else "n/a"
        notes[4] = "stored" if colour is not None else "n/a"
    tiles = (sample.frame_rgb(0), goal, stored, line, colour, variants["sobel"])
    return Row(key=sample.key, frames=len(sample), kind=kind, tiles=tiles, notes=tuple(notes))


# ------------------------------------------------------------------------------ drawing


def tile_size(rows: Sequence[Row], width: int) -> tuple[int, int]:
    """(w, h) of a tile: ``width`` wide, the first goal's aspect ratio, within 1:2 .. 2:1."""
    h0, w0 = rows[0].tiles[1].shape[:2] if rows and rows[0].tiles[1] is not None else (1, 1)
    height = round(width * h0 / w0)
    return width, int(min(max(height, width // 2), width * 2))


def sheet_size(n_rows: int, tile_w: int, tile_h: int) -> tuple[int, int]:
    """(width, height) in pixels of a contact sheet of ``n_rows`` rows."""
    width = GAP + len(COLUMNS) * (tile_w + GAP)
    height = HEADER_H + n_rows * (tile_h + GAP)  # the last GAP is the bottom margin
    return width, height


def draw_sheet(rows: Sequence[Row], tile: int = 160) -> np.ndarray:
    """The contact sheet, uint8 (H, W, 3) RGB."""
    if not rows:
        raise PreviewError("nothing to draw: no samples")
    tw, th = tile_size(rows, tile)
    width, height = sheet_size(len(rows), tw, th)
    sheet = np.empty((height, width, 3), np.uint8)
    sheet[:] = SHEET_BG
    for c, name in enumerate(COLUMNS):
        x = GAP + c * (tw + GAP)
        _text_centered(sheet, name, x, x + tw, HEADER_H - 10, 0.5, (235, 235, 235))
    for r, row in enumerate(rows):
        y = HEADER_H + r * (th + GAP)
        for c, img in enumerate(row.tiles):
            x = GAP + c * (tw + GAP)
            sheet[y : y + th, x : x + tw] = _tile(img, tw, th)
            _annotate(sheet, row, c, x, y, tw, th)
    return sheet


def _tile(img: np.ndarray | None, tw: int, th: int) -> np.ndarray:
    """``img`` fitted into (th, tw), aspect kept, on the tile background."""
    out = np.empty((th, tw, 3), np.uint8)
    out[:] = TILE_BG
    if img is None:
        return out
    h, w = img.shape[:2]
    s = min(tw / w, th / h)
    nw, nh = max(1, round(w * s)), max(1, round(h * s))
    interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
    small = cv2.resize(img, (nw, nh), interpolation=interp)
    x0, y0 = (tw - nw) // 2, (th - nh) // 2
    out[y0 : y0 + nh, x0 : x0 + nw] = small
    return out


def _annotate(sheet: np.ndarray, row: Row, col: int, x: int, y: int, tw: int, th: int) -> None:
    if col == 0:  # the episode under its first frame
        caption = _fit(f"{row.key}  T={row.frames}", tw - 8, 0.38)
        _badge(sheet, caption, x, y + th, (0, 0, 0), anchor="bottom", scale=0.38)
    elif col == 2:
        colour = KIND_COLOURS.get(row.kind, (90, 90, 90))
        _badge(sheet, row.kind, x, y, colour, anchor="top", scale=0.45)
    elif row.notes[col] == "n/a":
        _text_centered(sheet, "n/a", x, x + tw, y + th // 2 + 6, 0.6, (200, 200, 200))
    elif row.notes[col]:
        _badge(sheet, row.notes[col], x, y, (90, 90, 90), anchor="top", scale=0.4)


def _badge(
    sheet: np.ndarray,
    text: str,
    x: int,
    y: int,
    bg: tuple[int, int, int],
    anchor: str,
    scale: float,
) -> None:
    """White text on a filled box at the tile's top-left (anchor "top") or bottom-left corner."""
    (w, h), base = cv2.getTextSize(text, FONT, scale, 1)
    pad = 4
    box_h = h + base + pad
    y0 = y if anchor == "top" else y - box_h
    cv2.rectangle(sheet, (x, y0), (x + w + 2 * pad, y0 + box_h), bg, -1)
    cv2.putText(
        sheet, text, (x + pad, y0 + h + pad // 2), FONT, scale, (255, 255, 255), 1, cv2.LINE_AA
    )


def _text_centered(
    sheet: np.ndarray, text: str, x0: int, x1: int, baseline: int, scale: float, colour: tuple
) -> None:
    (w, _), _ = cv2.getTextSize(text, FONT, scale, 1)
    x = x0 + max(0, (x1 - x0 - w) // 2)
    cv2.putText(sheet, text, (x, baseline), FONT, scale, colour, 1, cv2.LINE_AA)


def _fit(text: str, max_w: int, scale: float) -> str:
    """``text`` cut with "..." so it fits ``max_w`` pixels."""
    if cv2.getTextSize(text, FONT, scale, 1)[0][0] <= max_w:
        return text
    while len(text) > 1 and cv2.getTextSize(text + "...", FONT, scale, 1)[0][0] > max_w:
        text = text[:-1]
    return text + "..."


# ------------------------------------------------------------------------------ the command


def load_translator(
    path: str | Path | None, manifest: dict[str, Any] | None, num_threads: int | None = None
) -> Any | None:
    """The translator for the line / colour columns, or None (with a warning) if none loads.

    An explicitly given ``path`` that fails to load is an error; the manifest's and the bundled
    default are tried in turn and may be missing. The precision is the one the shards were made
    with (manifest ``config.precision``), so the line column shows what relabel's T gave.
    """
    try:
        from sketchify.translate import Translator
    except ImportError as err:
        if path is not None:
            raise PreviewError(f"{path}: cannot load the translator: {err}") from err
        log.warning(
            "no translator available (%s): line and colour columns show the stored sketch", err
        )
        return None
    precision = (manifest or {}).get("config", {}).get("precision", "auto")
    if precision not in PRECISIONS:
        precision = "auto"

    def load(p: str | Path | None) -> Any:
        return Translator.load(p, precision=precision, num_threads=num_threads)

    if path is not None:
        return load(path)
    from sketchify.shards.manifest import BUNDLED_TRANSLATOR

    recorded = (manifest or {}).get("translator", {}).get("path")
    if recorded == BUNDLED_TRANSLATOR:  # relabel ran with the bundled default: load it below
        recorded = None
    for candidate in ([recorded] if recorded else []) + [None]:
        if candidate is not None and not Path(candidate).is_file():
            log.warning("translator %s recorded in the manifest is not there", candidate)
            continue
        try:
            translator = load(candidate)
        except SketchifyError as err:
            log.warning("translator %s: %s", candidate or "(default)", err)
            continue
        _warn_if_other(translator, manifest)
        return translator
    log.warning("no translator could be loaded: line and colour columns show the stored sketch")
    return None


def _warn_if_other(translator: Any, manifest: dict[str, Any] | None) -> None:
    want = (manifest or {}).get("translator", {}).get("sha256")
    have = getattr(translator, "sha256", None)
    if want and have and want != have:
        log.warning(
            "the translator differs from the one that made the shards (sha256 %s..)", want[:12]
        )


def augment_config(manifest: dict[str, Any] | None) -> AugmentConfig:
    """The AugmentConfig the shards were made with (for the colour wash and blur), else default."""
    section = (manifest or {}).get("config", {}).get("pipeline", {}).get("augment")
    if not isinstance(section, dict):
        return AugmentConfig()
    try:
        return AugmentConfig(**section)
    except (TypeError, SketchifyError):
        return AugmentConfig()


def read_samples(out: str | Path, n: int) -> tuple[list[Any], dict[str, Any] | None]:
    """The first ``n`` samples of ``out`` and its manifest (None when there is none)."""
    from sketchify.shards import MANIFEST_NAME, open_shards, read_manifest

    out = Path(out)
    if not out.exists():
        raise PreviewError(f"{out}: no such directory")
    manifest = read_manifest(out) if out.is_dir() and (out / MANIFEST_NAME).exists() else None
    # A look, not a check: shards are not hashed against the manifest (relabel --resume does that).
    samples = list(islice(open_shards(out, verify=False), n))
    if not samples:
        raise PreviewError(f"{out}: no samples (no shards, or empty shards)")
    return samples, manifest


def translate_goals(translator: Any | None, samples: Iterable[Any]) -> list[np.ndarray | None]:
    samples = list(samples)
    if translator is None:
        return [None] * len(samples)
    from sketchify.progress import bar as progress_bar

    out: list[np.ndarray | None] = []
    step = max(1, int(getattr(translator, "batch_size", 8)))
    bar = progress_bar(len(samples), "T(goal)", "goal", enabled=len(samples) > step)
    for i in range(0, len(samples), step):
        chunk = samples[i : i + step]
        out.extend(translator.translate([s.goal_rgb() for s in chunk]))
        bar.update(len(chunk))
    bar.close()
    return out


def write_png(path: str | Path, rgb: np.ndarray) -> None:
    """``rgb`` as a PNG at ``path``, written atomically."""
    from sketchify import io

    path = Path(path)
    if not path.parent.is_dir():
        raise PreviewError(f"{path}: directory {path.parent} does not exist")
    try:
        io.write_png(path, rgb)
    except OSError as err:
        raise PreviewError(f"{path}: cannot write: {err}") from err


def contact_sheet(
    out: str | Path,
    dest: str | Path,
    n: int = 16,
    translator: str | Path | None = None,
    tile: int = 160,
    num_threads: int | None = None,
) -> tuple[int, tuple[int, int]]:
    """Draw the first ``n`` episodes of ``out`` into the PNG ``dest``; (rows, (width, height))."""
    samples, manifest = read_samples(out, n)
    t = load_translator(translator, manifest, num_threads)
    rows = build_rows(samples, translate_goals(t, samples), augment_config(manifest))
    sheet = draw_sheet(rows, tile)
    write_png(dest, sheet)
    return len(rows), (sheet.shape[1], sheet.shape[0])
