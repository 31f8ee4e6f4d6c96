"""Small file helpers every stage shares: one-line errors, PNG files (with a text chunk),
JSON lines. Atomic replacement itself is ``atomic.py``; everything here that writes uses it.

numpy and OpenCV are imported where a PNG is encoded, so importing this module stays cheap (the
recording readers import it before relabel's forkserver starts).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any
from zlib import crc32

from sketchify.atomic import atomic_write_bytes

if TYPE_CHECKING:
    import numpy as np

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def one_line(err: BaseException, limit: int = 300) -> str:
    """An exception's message on one line (whitespace runs folded), at most ``limit`` chars;
    its type's name where it has no message."""
    text = " ".join(str(err).split()) or type(err).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


def typed_line(err: BaseException) -> str:
    """``Type: first line of the message`` (just ``Type`` without one): for errors from a
    library whose type says as much as its words (safetensors, torch.load)."""
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0] if text else ''}".rstrip(": ")


def encode_png(image: np.ndarray, *, rgb: bool = True) -> bytes:
    """uint8 gray (H, W) or colour (H, W, 3) -> PNG bytes with OpenCV's default settings.
    ``rgb``: colour arrives as RGB (False: already BGR, OpenCV's order)."""
    import cv2
    import numpy as np

    arr = image[:, :, ::-1] if rgb and image.ndim == 3 else image
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(arr))
    if not ok:  # OpenCV encodes any uint8 image; this is a dtype or shape it does not take
        raise ValueError(f"PNG encoding failed for a {image.dtype} array of shape {image.shape}")
    return buf.tobytes()


def write_png(path: str | Path, image: np.ndarray, *, rgb: bool = True,
              text: tuple[bytes, str] | None = None) -> None:  # fmt: skip
    """``image`` (as ``encode_png``) as a PNG at ``path``, atomically; ``text``: a (key, value)
    ``tEXt`` chunk to carry (``png_with_text``)."""
    path = Path(path)
    try:
        data = encode_png(image, rgb=rgb)
    except ValueError as err:
        raise OSError(f"{path}: {err}") from err
    if text is not None:
        data = png_with_text(data, *text)
    atomic_write_bytes(path, data)


def png_with_text(png: bytes, key: bytes, text: str) -> bytes:
    """``png`` with a tEXt chunk (key, text) right after its IHDR chunk."""
    body = b"tEXt" + key + b"\0" + text.encode("latin-1")
    chunk = (len(body) - 4).to_bytes(4, "big") + body + crc32(body).to_bytes(4, "big")
    ihdr_end = len(PNG_SIGNATURE) + 8 + int.from_bytes(png[8:12], "big") + 4
    return png[:ihdr_end] + chunk + png[ihdr_end:]


def png_text(path: str | Path, key: bytes) -> str | None:
    """The ``key`` tEXt of the PNG at ``path`` (its chunks before the image data), or None:
    no such chunk, not a PNG, or unreadable."""
    try:
        data = Path(path).read_bytes()
    except OSError:
        return None
    if not data.startswith(PNG_SIGNATURE):
        return None
    at = len(PNG_SIGNATURE)
    while at + 8 <= len(data):
        length, kind = int.from_bytes(data[at : at + 4], "big"), data[at + 4 : at + 8]
        if kind in (b"IDAT", b"IEND"):
            return None
        body = data[at + 8 : at + 8 + length]
        if kind == b"tEXt" and body.startswith(key + b"\0"):
            return body[len(key) + 1 :].decode("latin-1")
        at += 12 + length
    return None


def write_json_lines(path: str | Path, rows: Iterable[Mapping[str, Any]], *,
                     sort_keys: bool = False) -> None:  # fmt: skip
    """One JSON object a line, atomically."""
    text = "".join(json.dumps(row, sort_keys=sort_keys) + "\n" for row in rows)
    atomic_write_bytes(Path(path), text.encode("utf-8"))
