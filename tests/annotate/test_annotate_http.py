"""The HTTP contract of ``sketchify annotate``: listing, images, saves, drafts, and refusals."""

from __future__ import annotations

import json
import socket
from pathlib import Path

import cv2
import jsonschema
import numpy as np
import pytest
from annotate_fixtures import api_json, post_sketch, request, serving, sketch_png, tree, write_scene

from sketchify.translate.data import find_pairs

SCHEMAS = Path(__file__).resolve().parents[2] / "schemas"


@pytest.fixture
def scenes(tmp_path: Path) -> list[Path]:
    return [write_scene(tmp_path / "in" / "cam_a.png", seed=1),
            write_scene(tmp_path / "in" / "cam_b.jpg", 80, 48, seed=2)]


def test_listing_images_and_a_save_in_finetune_layout(tmp_path, scenes):
    out = tmp_path / "out"
    with serving(out, scenes, annotator="ann1") as server:
        status, items = api_json(server, "GET", "/api/items")
        assert status == 200
        assert [(it["name"], it["image"], it["done"]) for it in items] == [
            ("cam_a", "/img/cam_a", False), ("cam_b", "/img/cam_b", False)]
        assert (items[1]["width"], items[1]["height"]) == (80, 48)
        status, body = request(server, "GET", "/img/cam_b")
        assert status == 200 and body == scenes[1].read_bytes()  # served as it is, JPEG
        status, page = request(server, "GET", "/")
        assert status == 200 and b'<canvas id="sketch"' in page

        png = sketch_png(96, 64, [(10, 10, 80, 50)], alpha=True)  # transparent: saved on white
        assert post_sketch(server, "cam_a", png, "?strokes=3&seconds=12.5") == (
            201, {"saved": "sketches/cam_a_00.png"})
        assert post_sketch(server, "cam_a", png) == (201, {"saved": "sketches/cam_a_01.png"})
        status, items = api_json(server, "GET", "/api/items")
        assert [it["done"] for it in items] == [True, False]
        assert items[0]["sketch"] == "sketches/cam_a_01.png"

    saved = cv2.imread(str(out / "sketches" / "cam_a_00.png"), cv2.IMREAD_UNCHANGED)
    assert saved.shape == (64, 96, 3)  # RGB on white, no alpha
    assert saved[10, 10].max() < 60 and saved[30, 45].max() < 60 and saved[5, 90].min() == 255
    assert np.array_equal(cv2.imread(str(out / "images" / "cam_a.png")), cv2.imread(str(scenes[0])))
    rows = [json.loads(line) for line in (out / "annotations.jsonl").read_text().splitlines()]
    assert [r["sketch"] for r in rows] == ["sketches/cam_a_00.png", "sketches/cam_a_01.png"]
    assert rows[0]["annotator"] == "ann1" and rows[0]["mode"] == "line"
    assert rows[0]["strokes"] == 3 and rows[0]["seconds"] == 12.5 and rows[0]["source"] == str(scenes[0])
    schema = json.loads((SCHEMAS / "annotation.schema.json").read_text())
    for r in rows:
        jsonschema.validate(r, schema)
    layout, pairs = find_pairs(out)  # what finetune-gan --data DIR reads
    assert layout == "robot" and [(p.name, len(p.sketches)) for p in pairs] == [("cam_a", 2)]


def test_a_second_annotator_gets_the_next_number_and_done_is_per_annotator(tmp_path, scenes):
    out = tmp_path / "out"
    png = sketch_png(96, 64, [(0, 0, 95, 63)])
    with serving(out, scenes, annotator="ann1") as server:
        post_sketch(server, "cam_a", png)
    with serving(out, scenes, annotator="ann2") as server:
        assert [it["done"] for it in api_json(server, "GET", "/api/items")[1]] == [False, False]
        assert post_sketch(server, "cam_a", png)[1] == {"saved": "sketches/cam_a_01.png"}
    with serving(out, scenes, annotator="ann1") as server:  # a restart remembers what is done
        assert api_json(server, "GET", "/api/items")[1][0]["sketch"] == "sketches/cam_a_00.png"


def test_replacing_needs_the_sketch_named_explicitly(tmp_path, scenes):
    out = tmp_path / "out"
    with serving(out, scenes) as server:
        post_sketch(server, "cam_a", sketch_png(96, 64, [(0, 0, 95, 63)]))
        first = (out / "sketches" / "cam_a_00.png").read_bytes()
        other = sketch_png(96, 64, [(0, 63, 95, 0)])
        assert post_sketch(server, "cam_a", other)[1] == {"saved": "sketches/cam_a_01.png"}
        assert (out / "sketches" / "cam_a_00.png").read_bytes() == first
        status, body = post_sketch(server, "cam_a", other, "?replace=sketches/cam_a_00.png")
        assert (status, body) == (201, {"saved": "sketches/cam_a_00.png"})
        assert (out / "sketches" / "cam_a_00.png").read_bytes() != first
        before = tree(out)
        for bad in ("sketches/cam_a_07.png", "sketches/cam_b_00.png", "../cam_a_00.png",
                    "/etc/passwd", "sketches/../annotations.jsonl"):
            status, body = post_sketch(server, "cam_a", other, f"?replace={bad}")
            assert status in (400, 404) and "replace=" in body["error"], bad
        assert tree(out) == before
    rows = [json.loads(line) for line in (out / "annotations.jsonl").read_text().splitlines()]
    assert [r["replaced"] for r in rows] == [False, False, True]


def test_drafts_survive_a_restart_and_bad_drafts_are_refused(tmp_path, scenes):
    out = tmp_path / "out"
    draft = {"version": 1, "seconds": 4.0, "strokes": [
        {"tool": "pen", "color": "#e6194b", "width": 3, "pressure": True,
         "points": [[1.5, 2, 0.4], [30, 40.25, 0.7]]}]}
    with serving(out, scenes) as server:
        assert api_json(server, "GET", "/api/draft/cam_b")[1]["strokes"] == []
        status, body = api_json(server, "PUT", "/api/draft/cam_b", json.dumps(draft).encode(),
                                "application/json")
        assert (status, body) == (200, {"strokes": 1})
        before = tree(out)
        for bad in (b"not json", b"[]", b'{"strokes": [{"tool": "laser"}]}',
                    json.dumps({"strokes": [{**draft["strokes"][0], "points": [[1, "x", 0]]}]}).encode(),
                    json.dumps({"strokes": [{**draft["strokes"][0], "color": "red"}]}).encode()):
            status, body = api_json(server, "PUT", "/api/draft/cam_b", bad, "application/json")
            assert status == 400 and body["error"], bad
        assert tree(out) == before
    with serving(out, scenes) as server:
        assert api_json(server, "GET", "/api/draft/cam_b")[1] == draft


@pytest.mark.parametrize("path", [
    "/img/../../etc/passwd", "/img/..", "/img/%2e%2e/%2e%2e/etc/passwd", "/img/..%2f..%2fetc%2fpasswd",
    "/img/%2e%2e%2fcam_a", "/img//etc/passwd", "/img/cam_a/../cam_b", "/img/cam_c", "/img/cam_a.png",
    "/../../etc/passwd", "/static/../server.py", "/static/%2e%2e/server.py", "//etc/passwd",
    "/api/draft/..%2f..%2fescape", "/api/draft/%2e%2e", "/img/cam%5fa", "http://127.0.0.1/img/cam_a",
])
def test_traversal_and_unknown_names_are_404(tmp_path, scenes, path):
    out = tmp_path / "out"
    with serving(out, scenes) as server:
        status, body = request(server, "GET", path)
        assert status == 404, (path, body)
        assert b"passwd" not in body or b"no such resource" in body


@pytest.mark.parametrize("path", [
    "/api/sketch/..%2f..%2fescape", "/api/sketch/../../escape", "/api/sketch/%2e%2e",
    "/api/sketch//tmp/escape", "/api/sketch/nobody", "/api/draft/../../escape",
    "/api/draft/%2e%2e%2fescape", "/api/draft//tmp/escape", "/api/draft/nobody",
])
def test_writes_to_traversal_paths_are_404_and_write_nothing(tmp_path, scenes, path):
    out = tmp_path / "out"
    with serving(out, scenes) as server:
        before = tree(tmp_path)
        kind = "image/png" if "sketch" in path else "application/json"
        body = sketch_png(96, 64, [(0, 0, 9, 9)]) if "sketch" in path else b'{"strokes": []}'
        method = "POST" if "sketch" in path else "PUT"
        status, _ = request(server, method, path, body, {"Content-Type": kind})
        assert status == 404, path
        assert tree(tmp_path) == before


def test_bad_bodies_are_refused_with_a_reason_and_nothing_written(tmp_path, scenes):
    out = tmp_path / "out"
    with serving(out, scenes, max_sketch_bytes=4096) as server:
        before = tree(out)
        good = sketch_png(96, 64, [(0, 0, 95, 63)])
        cases = [
            (sketch_png(95, 64, [(0, 0, 9, 9)]), "image/png", 422, "the sketch is 95x64, the image 'cam_a' is 96x64"),
            (b"GIF89a" + b"\0" * 100, "image/png", 415, "not a PNG"),
            (good[:60], "image/png", 400, "does not decode"),
            (good, "text/plain", 415, "Content-Type must be image/png"),
            (b"\x89PNG\r\n\x1a\n" + b"\0" * 5000, "image/png", 413, "over the 4096-byte limit"),
        ]
        for body, kind, want, reason in cases:
            status, got = request(server, "POST", "/api/sketch/cam_a", body, {"Content-Type": kind})
            assert status == want and reason in json.loads(got)["error"], (want, got)
        status, got = request(server, "POST", "/api/sketch/cam_a", None, {"Content-Type": "image/png"})
        assert status == 411
        assert tree(out) == before


def test_foreign_host_and_origin_are_refused(tmp_path, scenes):
    out = tmp_path / "out"
    with serving(out, scenes) as server:
        for host in ("evil.example", f"evil.example:{server.port}", "127.0.0.1", f"127.0.0.2:{server.port}", ""):
            status, body = request(server, "GET", "/api/items", headers={"Host": host})
            assert status == 403 and b"is not this server" in body, host
        assert request(server, "GET", "/api/items", headers={"Host": f"localhost:{server.port}"})[0] == 200
        before = tree(out)
        png = sketch_png(96, 64, [(0, 0, 9, 9)])
        status, body = request(server, "POST", "/api/sketch/cam_a", png,
                               {"Content-Type": "image/png", "Origin": "http://evil.example"})
        assert status == 403 and b"Origin" in body
        status, _ = request(server, "POST", "/api/sketch/cam_a", png,
                            {"Content-Type": "image/png", "Sec-Fetch-Site": "cross-site"})
        assert status == 403
        assert request(server, "OPTIONS", "/api/sketch/cam_a")[0] == 404  # no CORS preflight
        assert tree(out) == before


def test_listens_on_loopback_only(tmp_path, scenes):
    with serving(tmp_path / "out", scenes) as server:
        assert server.socket.getsockname()[0] == "127.0.0.1"
        assert server.url == f"http://127.0.0.1:{server.port}/"
        # any non-loopback address of this machine must not reach the server
        addresses = {info[4][0] for info in socket.getaddrinfo(socket.gethostname(), None, socket.AF_INET)}
        for address in addresses - {"127.0.0.1"}:
            if address.startswith("127."):
                continue
            with pytest.raises(OSError), socket.create_connection((address, server.port), timeout=2):
                pass


def test_an_image_copy_that_differs_is_not_overwritten(tmp_path, scenes):
    out = tmp_path / "out"
    with serving(out, scenes) as server:
        post_sketch(server, "cam_a", sketch_png(96, 64, [(0, 0, 9, 9)]))
    other = write_scene(tmp_path / "elsewhere" / "cam_a.png", seed=9)  # same name, other pixels
    from sketchify.annotate import AnnotateConfig, SketchStore, collect_images

    items, _ = collect_images([other, scenes[1]])
    store = SketchStore(AnnotateConfig(out=out), items)
    assert list(store.items) == ["cam_b"]
    assert "already holds a different image named 'cam_a'" in store.failures[0].reason
    assert np.array_equal(cv2.imread(str(out / "images" / "cam_a.png")), cv2.imread(str(scenes[0])))
