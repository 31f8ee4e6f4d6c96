"""Helpers for the annotate tests: images drawn with OpenCV, a server on a thread, HTTP calls."""

from __future__ import annotations

import contextlib
import http.client
import json
import threading
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from sketchify.annotate import AnnotateConfig, SketchStore, collect_images, make_server
from sketchify.annotate.server import AnnotationServer


def write_scene(path: Path, width: int = 96, height: int = 64, seed: int = 0) -> Path:
    """A small 'tabletop': gray counter, two coloured blocks, written as PNG (or JPEG by suffix)."""
    rng = np.random.default_rng(seed)
    bgr = np.full((height, width, 3), (150, 160, 170), np.uint8)
    for _ in range(2):
        x, y = int(rng.integers(4, width - 24)), int(rng.integers(4, height - 20))
        colour = tuple(int(c) for c in rng.integers(30, 230, size=3))
        cv2.rectangle(bgr, (x, y), (x + 18, y + 14), colour, -1)
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), bgr)
    return path


def sketch_png(width: int, height: int, lines: list[tuple[int, int, int, int]], thickness: int = 2,
               alpha: bool = False) -> bytes:
    """Dark lines on white (or on transparent, as RGBA, when ``alpha``) as PNG bytes."""
    if alpha:
        img = np.zeros((height, width, 4), np.uint8)
        for x0, y0, x1, y1 in lines:
            cv2.line(img, (x0, y0), (x1, y1), (0, 0, 0, 255), thickness)
    else:
        img = np.full((height, width, 3), 255, np.uint8)
        for x0, y0, x1, y1 in lines:
            cv2.line(img, (x0, y0), (x1, y1), (0, 0, 0), thickness)
    ok, buf = cv2.imencode(".png", img)
    assert ok
    return buf.tobytes()


@contextlib.contextmanager
def serving(out: Path, images: list[Path], **config) -> Iterator[AnnotationServer]:
    """A SketchStore over ``images`` writing to ``out``, served on 127.0.0.1 from a thread."""
    items, failures = collect_images(images)
    assert not failures, failures
    store = SketchStore(AnnotateConfig(out=out, **config), items)
    server = make_server(store)
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    try:
        yield server
    finally:
        server.shutdown()
        server.server_close()
        thread.join(5)


def request(server: AnnotationServer, method: str, path: str, body: bytes | None = None,
            headers: dict[str, str] | None = None) -> tuple[int, bytes]:
    """(status, body) of one request, the path sent exactly as given (no normalization)."""
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=10)
    try:
        conn.putrequest(method, path, skip_host=True, skip_accept_encoding=True)
        sent = {"Host": f"127.0.0.1:{server.port}", **(headers or {})}
        if body is not None:
            sent.setdefault("Content-Length", str(len(body)))
        for key, value in sent.items():
            conn.putheader(key, value)
        conn.endheaders()
        if body is not None:
            conn.send(body)
        response = conn.getresponse()
        return response.status, response.read()
    finally:
        conn.close()


def api_json(server: AnnotationServer, method: str, path: str, body: bytes | None = None,
             content_type: str | None = None) -> tuple[int, object]:
    headers = {"Content-Type": content_type} if content_type else {}
    status, data = request(server, method, path, body, headers)
    return status, json.loads(data)


def post_sketch(server: AnnotationServer, name: str, png: bytes, query: str = "") -> tuple[int, object]:
    return api_json(server, "POST", f"/api/sketch/{name}{query}", png, "image/png")


def tree(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` with its bytes: to show a refused request wrote nothing."""
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}
