"""The workflow annotate serves, end to end on simulator goal frames:
relabel the bundled sim recordings -> ``annotate --from-shards`` -> sketches saved through the
page's HTTP API -> ``finetune-gan --init latest_net_G.pth --data DIR`` (held-out L1 falls) ->
``relabel --translator`` with the fine-tuned checkpoint."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import torch
from annotate_fixtures import api_json, post_sketch, request

from sketchify.annotate import AnnotateConfig, SketchStore, items_from_shards, make_server
from sketchify.cli import main
from sketchify.translate.checkpoints import file_sha256
from sketchify.translate.finetune import read_metrics
from sketchify.translate.generators import GeneratorConfig, build_generator

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "bags"


def _photosketch_like_pth(path: Path) -> Path:
    """A tiny untrained pix2pix generator saved the way PhotoSketch ships latest_net_G.pth."""
    torch.manual_seed(0)
    generator = build_generator(GeneratorConfig(arch="resnet_6blocks", ngf=4))
    torch.save({f"module.{k}": v for k, v in generator.state_dict().items()}, path)
    return path


def _drawn_sketch(goal_png: bytes) -> bytes:
    """What a careful annotator draws: the goal's contours, dark on white, at the goal's size."""
    gray = cv2.imdecode(np.frombuffer(goal_png, np.uint8), cv2.IMREAD_GRAYSCALE)
    edges = cv2.Canny(cv2.GaussianBlur(gray, (5, 5), 0), 40, 110)
    strokes = cv2.dilate(edges, np.ones((5, 5), np.uint8)) > 0
    sketch = np.where(strokes, 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".png", sketch)
    assert ok
    return buf.tobytes()


def test_sketches_from_the_page_fine_tune_the_translator_for_relabel(tmp_path):
    import threading

    init = _photosketch_like_pth(tmp_path / "latest_net_G.pth")
    shards = tmp_path / "shards"
    assert main(["relabel", str(EXAMPLES), str(shards), "--translator", str(init), "--threads", "1"]) == 0

    # annotate --from-shards: the hindsight goals, sketched and saved through the HTTP API
    items, failures = items_from_shards(shards)
    assert not failures and len(items) >= 6
    data = tmp_path / "sketches"
    server = make_server(SketchStore(AnnotateConfig(out=data, annotator="sim"), items))
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    try:
        for entry in api_json(server, "GET", "/api/items")[1]:
            status, goal = request(server, "GET", entry["image"])
            assert status == 200
            png = cv2.imencode(".png", cv2.imdecode(np.frombuffer(goal, np.uint8), cv2.IMREAD_COLOR))[1]
            assert post_sketch(server, entry["name"], _drawn_sketch(png.tobytes()))[0] == 201
        assert all(it["done"] for it in api_json(server, "GET", "/api/items")[1])
    finally:
        server.shutdown()
        server.server_close()
    assert len(list((data / "sketches").glob("*_00.png"))) == len(items)

    run = tmp_path / "run"
    code = main([
        "finetune-gan", "--init", str(init), "--data", str(data), "--out", str(run),
        "--netD", "patch", "--ndf", "4", "--n-layers-D", "2", "--steps", "40", "--batch-size", "4",
        "--lr", "1e-3", "--load-size", "36", "--fine-size", "32", "--checkpoint-every", "20",
        "--heldout-fraction", "0.25", "--threads", "1",
    ])  # fmt: skip
    assert code == 0
    header, *rows = read_metrics(run)
    assert header["data"]["sources"][0]["layout"] == "robot" and len(header["data"]["heldout"]) >= 1
    before, after = rows[0]["heldout_l1"], rows[-1]["heldout_l1"]
    # observed (1 thread): 0.89 -> 0.67 by step 40. The untrained net is mid-gray; 40 steps at
    # 32 px learn the white page and where strokes are dense, not yet crisp lines (F-score stays
    # low: tests/translate/test_finetune.py shows lines being learned over 240 steps).
    assert rows[-1]["step"] == 40 and after < before - 0.15, (before, after)

    # relabel --translator with the fine-tuned T (two recordings are enough to show it is used)
    some = tmp_path / "some"
    some.mkdir()
    for path in sorted(EXAMPLES.iterdir())[:2]:
        (shutil.copytree if path.is_dir() else shutil.copy2)(path, some / path.name)
    out2 = tmp_path / "shards2"
    translator = run / "translator.safetensors"
    assert main(["relabel", str(some), str(out2), "--translator", str(translator), "--threads", "1"]) == 0
    manifest = json.loads((out2 / "manifest.json").read_text())
    assert manifest["translator"]["sha256"] == file_sha256(translator)
    assert manifest["translator"]["config"]["preprocess"]["load_size"] == 32
