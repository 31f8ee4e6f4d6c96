"""The output folder of ``sketchify annotate``: sketches, image copies, annotations, drafts.

```
DIR/images/<name>.png          the image, copied at its first sketch
DIR/sketches/<name>_NN.png     one per sketch, RGB on white at the image's size
DIR/annotations.jsonl          one line per saved sketch
DIR/drafts/<annotator>/<name>.json   the stroke list being drawn (autosaved by the page)
```

A new sketch takes the next free NN (over every annotator and repeat) and is published with a
hard link, so two savers never share a number and nothing is overwritten; replacing a sketch
needs its path named explicitly (the page asks for confirmation first). Every check on a request
comes before the first byte is written, so a refused request leaves the folder as it was.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from sketchify.annotate.errors import AnnotateError
from sketchify.annotate.items import NAME, Failure, Item, encode_png
from sketchify.atomic import atomic_write_bytes, fsync_dir
from sketchify.episodes.errors import ImageDecodeError
from sketchify.episodes.images import probe_size, sniff_format
from sketchify.errors import located

MODES = ("line", "freehand")
ANNOTATIONS = "annotations.jsonl"
MAX_STROKES = 20_000
MAX_POINTS = 2_000_000
_COLOUR = re.compile(r"^#[0-9a-fA-F]{6}$")
_TOOLS = ("pen", "eraser")


class RequestRefused(AnnotateError):
    """A request the store refuses; ``status`` is the HTTP status to answer with."""

    def __init__(self, status: int, reason: str):
        super().__init__(reason)
        self.status = status


@dataclass(frozen=True)
class AnnotateConfig:
    """Where sketches go and who draws them; echoed into every annotations line."""

    out: Path
    annotator: str = "anonymous"
    mode: str = "line"
    max_sketch_bytes: int = 16 * 1024 * 1024
    max_draft_bytes: int = 8 * 1024 * 1024

    def __post_init__(self) -> None:
        if not NAME.match(self.annotator):
            raise AnnotateError(
                f"annotator {self.annotator!r} must be 1-96 letters, digits, '_' or '-'"
            )
        if self.mode not in MODES:
            raise AnnotateError(f"mode must be one of {', '.join(MODES)}, not {self.mode!r}")
        for key in ("max_sketch_bytes", "max_draft_bytes"):
            if getattr(self, key) < 1024:
                raise AnnotateError(f"{key} must be at least 1024, not {getattr(self, key)!r}")

    def to_json(self) -> dict[str, Any]:
        return {**asdict(self), "out": str(self.out)}


class SketchStore:
    """The items and the output folder; thread-safe (the server answers from several threads)."""

    def __init__(self, config: AnnotateConfig, items: list[Item]):
        self.config = config
        self.root = Path(config.out)
        self._lock = threading.Lock()
        try:
            for sub in ("images", "sketches", f"drafts/{config.annotator}"):
                (self.root / sub).mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise AnnotateError(located(self.root, f"cannot create the output folder: {err}")) from err
        self.failures: list[Failure] = []
        self.items: dict[str, Item] = {}
        for item in items:
            clash = self._image_clash(item)
            if clash:
                self.failures.append(Failure(item.source, clash))
            else:
                self.items[item.name] = item
        self._mine = self._read_annotations()

    # ------------------------------------------------------------------------------ reading

    def _image_clash(self, item: Item) -> str | None:
        """Why ``item`` cannot use this folder: images/<name>.png already holds another image."""
        copy = self.root / "images" / f"{item.name}.png"
        if not copy.exists():
            return None
        pixels = cv2.imread(str(copy), cv2.IMREAD_COLOR)
        if pixels is not None and np.array_equal(cv2.cvtColor(pixels, cv2.COLOR_BGR2RGB), item.rgb()):
            return None
        return f"{copy} already holds a different image named {item.name!r} (use another --out)"

    def _read_annotations(self) -> dict[str, str]:
        """name -> this annotator's latest sketch that still exists (bad lines are skipped)."""
        mine: dict[str, str] = {}
        path = self.root / ANNOTATIONS
        if not path.exists():
            return mine
        for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
            try:
                row = json.loads(line)
                name, who, sketch = row["name"], row["annotator"], row["sketch"]
            except (ValueError, KeyError, TypeError):
                continue
            if who == self.config.annotator and name in self.items and (self.root / sketch).is_file():
                mine[name] = sketch
        return mine

    def item(self, name: str) -> Item:
        found = self.items.get(name) if NAME.match(name) else None
        if found is None:
            raise RequestRefused(404, f"no image named {name!r}")
        return found

    def listing(self) -> list[dict[str, Any]]:
        """``GET /api/items``: one entry per image, in order."""
        with self._lock:
            return [
                {"name": it.name, "image": f"/img/{it.name}", "done": it.name in self._mine,
                 "width": it.width, "height": it.height, "sketch": self._mine.get(it.name)}
                for it in self.items.values()
            ]  # fmt: skip

    # ------------------------------------------------------------------------------ sketches

    def save_sketch(
        self, name: str, body: bytes, strokes: int = 0, seconds: float = 0.0,
        replace: str | None = None,
    ) -> str:
        """Check a PNG body, then write it on white; the sketch's path relative to DIR."""
        item = self.item(name)
        rgb = self._check_sketch(item, body)
        png = encode_png(rgb)
        with self._lock:
            target = self._replace_target(name, replace) if replace else None
            self._write_image_copy(item)
            if target is None:
                target = self._publish_new(name, png)
            else:
                atomic_write_bytes(target, png)
            rel = target.relative_to(self.root).as_posix()
            self._append_annotation(item, rel, strokes, seconds, replaced=replace is not None)
            self._mine[name] = rel
        return rel

    def _check_sketch(self, item: Item, body: bytes) -> np.ndarray:
        if sniff_format(body) != "png":
            raise RequestRefused(415, "the body is not a PNG")
        try:
            width, height = probe_size(body)
        except ImageDecodeError as err:
            raise RequestRefused(400, f"the PNG has no readable header: {err}") from err
        if (width, height) != (item.width, item.height):
            raise RequestRefused(
                422, f"the sketch is {width}x{height}, the image {item.name!r} is "
                     f"{item.width}x{item.height}",
            )  # fmt: skip
        raw = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.shape[:2] != (height, width):
            raise RequestRefused(400, "the PNG does not decode (truncated or damaged)")
        return on_white(raw)

    def _replace_target(self, name: str, replace: str) -> Path:
        match = re.fullmatch(r"sketches/(?P<stem>[A-Za-z0-9_-]+)_(?P<nn>\d{2,})\.png", replace)
        if match is None or match["stem"] != name:
            raise RequestRefused(400, f"replace={replace!r} is not one of {name!r}'s sketches")
        target = self.root / replace
        if not target.is_file():
            raise RequestRefused(404, f"replace={replace!r}: no such sketch")
        return target

    def _write_image_copy(self, item: Item) -> None:
        copy = self.root / "images" / f"{item.name}.png"
        if not copy.exists():
            atomic_write_bytes(copy, item.png_bytes())

    def _publish_new(self, name: str, png: bytes) -> Path:
        """Write ``sketches/<name>_NN.png`` with the next free NN; never replaces a file."""
        folder = self.root / "sketches"
        tmp = folder / f".{name}.{os.getpid()}.{threading.get_ident()}.tmp"
        with open(tmp, "wb") as f:
            f.write(png)
            f.flush()
            os.fsync(f.fileno())
        try:
            nn = next_index(folder, name)
            while True:
                target = folder / f"{name}_{nn:02d}.png"
                try:
                    os.link(tmp, target)  # fails if target exists: no overwrite, even across processes
                    break
                except FileExistsError:
                    nn += 1
        finally:
            with contextlib.suppress(OSError):
                tmp.unlink()
        fsync_dir(folder)
        return target

    def _append_annotation(self, item: Item, rel: str, strokes: int, seconds: float,
                           replaced: bool) -> None:
        row = {
            "name": item.name, "annotator": self.config.annotator, "mode": self.config.mode,
            "strokes": int(strokes), "seconds": round(float(seconds), 1), "sketch": rel,
            "image": f"images/{item.name}.png", "width": item.width, "height": item.height,
            "source": item.source, "replaced": replaced, "saved_ns": time.time_ns(),
        }  # fmt: skip
        line = (json.dumps(row, sort_keys=True) + "\n").encode("utf-8")
        # one write() to an O_APPEND file: lines from several servers never interleave
        fd = os.open(self.root / ANNOTATIONS, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        try:
            os.write(fd, line)
            os.fsync(fd)
        finally:
            os.close(fd)

    # ------------------------------------------------------------------------------ drafts

    def _draft_path(self, name: str) -> Path:
        self.item(name)
        return self.root / "drafts" / self.config.annotator / f"{name}.json"

    def get_draft(self, name: str) -> dict[str, Any]:
        path = self._draft_path(name)
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return {"version": 1, "strokes": [], "seconds": 0.0}
        except ValueError:  # a damaged draft is kept on disk for a person to look at
            return {"version": 1, "strokes": [], "seconds": 0.0, "damaged": True}

    def put_draft(self, name: str, body: bytes) -> int:
        """Store a draft after checking it; the number of strokes."""
        path = self._draft_path(name)
        try:
            draft = json.loads(body)
        except (ValueError, UnicodeDecodeError) as err:
            raise RequestRefused(400, f"the draft is not JSON: {err}") from err
        check_draft(draft)
        with self._lock:
            atomic_write_bytes(path, json.dumps(draft, separators=(",", ":")).encode("utf-8"))
        return len(draft["strokes"])


def next_index(folder: Path, name: str) -> int:
    """One more than the highest NN of ``<name>_NN.*`` in ``folder`` (0 when there is none)."""
    pattern = re.compile(rf"^{re.escape(name)}_(\d+)\.(png|jpg|jpeg)$", re.IGNORECASE)
    found = [int(m[1]) for p in folder.iterdir() if (m := pattern.match(p.name))]
    return max(found) + 1 if found else 0


def on_white(raw: np.ndarray) -> np.ndarray:
    """A decoded PNG (gray, BGR or BGRA, 8 or 16 bit) composited on white -> uint8 RGB."""
    if raw.dtype == np.uint16:
        raw = (raw >> 8).astype(np.uint8)
    if raw.ndim == 2:
        return cv2.cvtColor(raw, cv2.COLOR_GRAY2RGB)
    if raw.shape[2] == 4:
        alpha = raw[:, :, 3:4].astype(np.float32) / 255.0
        bgr = raw[:, :, :3].astype(np.float32) * alpha + 255.0 * (1.0 - alpha)
        raw = np.clip(bgr + 0.5, 0, 255).astype(np.uint8)
    return cv2.cvtColor(raw, cv2.COLOR_BGR2RGB)


def check_draft(draft: Any) -> None:
    """RequestRefused(400) unless ``draft`` is {"strokes": [...], "seconds": s, ...} as the page
    writes it: each stroke {"tool", "color", "width", "points": [[x, y, pressure], ...]}."""
    if not isinstance(draft, dict) or not isinstance(draft.get("strokes"), list):
        raise RequestRefused(400, 'the draft must be an object with a "strokes" list')
    strokes = draft["strokes"]
    if len(strokes) > MAX_STROKES:
        raise RequestRefused(400, f"the draft has {len(strokes)} strokes (at most {MAX_STROKES})")
    if not _number(draft.get("seconds", 0.0)):
        raise RequestRefused(400, '"seconds" must be a number')
    total = 0
    for i, stroke in enumerate(strokes):
        reason = _stroke_problem(stroke)
        if reason:
            raise RequestRefused(400, f"stroke {i}: {reason}")
        total += len(stroke["points"])
    if total > MAX_POINTS:
        raise RequestRefused(400, f"the draft has {total} points (at most {MAX_POINTS})")


def _stroke_problem(stroke: Any) -> str | None:
    if not isinstance(stroke, dict):
        return "not an object"
    if stroke.get("tool") not in _TOOLS:
        return f"tool must be one of {', '.join(_TOOLS)}"
    if not isinstance(stroke.get("color"), str) or not _COLOUR.match(stroke["color"]):
        return "color must be #rrggbb"
    if not _number(stroke.get("width")) or not 0 < stroke["width"] <= 512:
        return "width must be a number in (0, 512]"
    points = stroke.get("points")
    if not isinstance(points, list) or not points:
        return "points must be a non-empty list"
    for p in points:
        if not (isinstance(p, list) and len(p) == 3 and all(_number(v) for v in p)):
            return "each point must be [x, y, pressure] numbers"
    return None


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
