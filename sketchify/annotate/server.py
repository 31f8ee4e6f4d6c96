"""The HTTP side of ``sketchify annotate``: a stdlib ThreadingHTTPServer on 127.0.0.1 only.

Routes (docs/annotate.md has the contract):

```
GET  /                      the page          GET  /static/app.js, /static/app.css
GET  /api/config            annotator, mode   GET  /api/items   [{"name", "image", "done", ...}]
GET  /img/<name>            a listed image    POST /api/sketch/<name>[?strokes=&seconds=&replace=]
GET  /api/draft/<name>      stroke JSON       PUT  /api/draft/<name>
```

Paths are matched on the raw request target, before any percent-decoding: a name is letters,
digits, ``_`` and ``-`` and must be listed, so ``..``, absolute paths and encoded traversals
(``%2e%2e``, ``%2f``) can only ever be a 404. Requests whose Host is not this server's loopback
address are refused (DNS rebinding), and so are writes from another Origin (CSRF); a write must
carry its exact Content-Type, which a cross-site form cannot send without a preflight we never
answer.
"""

from __future__ import annotations

import json
import logging
import re
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any
from urllib.parse import parse_qs

from sketchify.annotate.store import RequestRefused, SketchStore

log = logging.getLogger("sketchify")

HOST = "127.0.0.1"
STATIC = {  # URL path -> (package file, media type)
    "/": ("index.html", "text/html; charset=utf-8"),
    "/static/app.js": ("app.js", "text/javascript; charset=utf-8"),
    "/static/app.css": ("app.css", "text/css; charset=utf-8"),
}
_NAME = r"(?P<name>[A-Za-z0-9_-]{1,96})"
ROUTES = {
    ("GET", re.compile(r"/api/config")): "config",
    ("GET", re.compile(r"/api/items")): "items",
    ("GET", re.compile(rf"/img/{_NAME}")): "image",
    ("POST", re.compile(rf"/api/sketch/{_NAME}")): "sketch",
    ("GET", re.compile(rf"/api/draft/{_NAME}")): "get_draft",
    ("PUT", re.compile(rf"/api/draft/{_NAME}")): "put_draft",
}
CSP = ("default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' blob: data:; "
       "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'")


def _static(file: str) -> bytes:
    return resources.files("sketchify.annotate").joinpath("static", file).read_bytes()


class AnnotationServer(ThreadingHTTPServer):
    """Serves one SketchStore; ``url`` is where the page is."""

    # Ctrl+C never waits on an open browser connection: handler threads are daemons, and closing
    # the server does not join them (ThreadingMixIn joins even daemon threads by default).
    daemon_threads = True
    block_on_close = False

    def __init__(self, store: SketchStore, port: int = 0):
        self.store = store
        super().__init__((HOST, port), AnnotationHandler)
        self.port = int(self.server_address[1])
        self.allowed_hosts = {f"{HOST}:{self.port}", f"localhost:{self.port}"}
        self.allowed_origins = {f"http://{h}" for h in self.allowed_hosts}
        self.pages = {path: (_static(file), kind) for path, (file, kind) in STATIC.items()}

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.port}/"


def make_server(store: SketchStore, port: int = 0) -> AnnotationServer:
    """Bind 127.0.0.1:``port`` (0: a free one); OSError when the port is taken."""
    return AnnotationServer(store, port)


class AnnotationHandler(BaseHTTPRequestHandler):
    server: AnnotationServer
    server_version = "sketchify-annotate"
    sys_version = ""
    timeout = 60  # seconds a connection may stall before its thread gives up

    def log_message(self, format: str, *args: Any) -> None:
        log.debug("annotate: " + format, *args)

    def do_GET(self) -> None:
        self._handle("GET")

    def do_POST(self) -> None:
        self._handle("POST")

    def do_PUT(self) -> None:
        self._handle("PUT")

    def do_DELETE(self) -> None:
        self._handle("DELETE")

    def do_OPTIONS(self) -> None:  # no CORS: a cross-origin preflight gets nothing it can use
        self._handle("OPTIONS")

    # ------------------------------------------------------------------------------ dispatch

    def _handle(self, method: str) -> None:
        try:
            self._check_host()
            path, _, query = self.path.partition("?")
            if method == "GET" and path in self.server.pages:
                body, kind = self.server.pages[path]
                self._send(200, body, kind)
                return
            for (verb, pattern), action in ROUTES.items():
                match = pattern.fullmatch(path)
                if match and verb == method:
                    getattr(self, f"_{action}")(match.groupdict().get("name"), parse_qs(query))
                    return
            raise RequestRefused(404, f"no such resource: {method} {path[:200]}")
        except RequestRefused as err:
            self._send_json(err.status, {"error": str(err)})
        except Exception as err:  # a bug must not kill the server thread silently
            log.exception("annotate: %s %s failed", method, self.path[:200])
            self._send_json(500, {"error": f"internal error: {type(err).__name__}: {err}"})

    def _check_host(self) -> None:
        host = self.headers.get("Host", "")
        if host not in self.server.allowed_hosts:
            self.close_connection = True
            raise RequestRefused(
                403, f"Host {host[:100]!r} is not this server (127.0.0.1 or localhost "
                     f"port {self.server.port})",
            )  # fmt: skip

    def _check_write(self, content_type: str) -> None:
        origin = self.headers.get("Origin")
        if origin is not None and origin not in self.server.allowed_origins:
            raise RequestRefused(403, f"writes from Origin {origin[:100]!r} are refused")
        if self.headers.get("Sec-Fetch-Site", "same-origin") not in ("same-origin", "none"):
            raise RequestRefused(403, "cross-site writes are refused")
        got = (self.headers.get("Content-Type") or "").split(";")[0].strip().lower()
        if got != content_type:
            raise RequestRefused(415, f"Content-Type must be {content_type}, not {got!r}")

    def _body(self, limit: int) -> bytes:
        """The request body, refused before reading it when it is over ``limit`` bytes."""
        length = self.headers.get("Content-Length")
        if self.headers.get("Transfer-Encoding"):
            self.close_connection = True
            raise RequestRefused(411, "send a Content-Length, not a chunked body")
        if length is None or not length.isdigit():
            self.close_connection = True
            raise RequestRefused(411, "a Content-Length header is required")
        if int(length) > limit:
            self.close_connection = True  # the unread body must not be parsed as a request
            raise RequestRefused(413, f"the body is {int(length)} bytes, over the {limit}-byte limit")
        body = self.rfile.read(int(length))
        if len(body) != int(length):
            raise RequestRefused(400, f"the body ended after {len(body)} of {length} bytes")
        return body

    # ------------------------------------------------------------------------------ actions

    def _config(self, _name: None, _query: dict) -> None:
        store = self.server.store
        self._send_json(200, {"annotator": store.config.annotator, "mode": store.config.mode,
                              "count": len(store.items)})

    def _items(self, _name: None, _query: dict) -> None:
        self._send_json(200, self.server.store.listing())

    def _image(self, name: str, _query: dict) -> None:
        item = self.server.store.item(name)
        self._send(200, item.data, item.media_type)

    def _sketch(self, name: str, query: dict[str, list[str]]) -> None:
        store = self.server.store
        store.item(name)  # an unknown name is a 404 before the body is read
        self._check_write("image/png")
        body = self._body(store.config.max_sketch_bytes)
        saved = store.save_sketch(
            name, body, strokes=_int(query, "strokes"), seconds=_float(query, "seconds"),
            replace=(query.get("replace") or [None])[0],
        )  # fmt: skip
        self._send_json(201, {"saved": saved})

    def _get_draft(self, name: str, _query: dict) -> None:
        self._send_json(200, self.server.store.get_draft(name))

    def _put_draft(self, name: str, _query: dict) -> None:
        store = self.server.store
        store.item(name)
        self._check_write("application/json")
        strokes = store.put_draft(name, self._body(store.config.max_draft_bytes))
        self._send_json(200, {"strokes": strokes})

    # ------------------------------------------------------------------------------ replies

    def _send_json(self, status: int, payload: Any) -> None:
        self._send(status, json.dumps(payload).encode("utf-8"), "application/json")

    def _send(self, status: int, body: bytes, kind: str) -> None:
        self.send_response(status, HTTPStatus(status).phrase)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Content-Security-Policy", CSP)
        self.send_header("Referrer-Policy", "no-referrer")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)


def _int(query: dict[str, list[str]], key: str) -> int:
    try:
        return max(0, int((query.get(key) or ["0"])[0]))
    except ValueError:
        raise RequestRefused(400, f"{key} must be an integer") from None


def _float(query: dict[str, list[str]], key: str) -> float:
    try:
        value = float((query.get(key) or ["0"])[0])
    except ValueError:
        raise RequestRefused(400, f"{key} must be a number") from None
    if not 0 <= value < 1e7:
        raise RequestRefused(400, f"{key} must be a number of seconds >= 0")
    return value
