"""`sketchify translate`: export a legacy .pth, translate images end to end, partial failures."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from sketchify.cli import main
from sketchify.translate.backends import native
from sketchify.translate.checkpoints import load_translator
from sketchify.translate.generators import GeneratorConfig, build_generator
from sketchify.translate.translator import Translator


def write_photosketch_pth(path):
    torch.manual_seed(0)
    net = build_generator(GeneratorConfig("resnet_9blocks", 4, "batch", 3, 1, use_dropout=True))
    for m in net.modules():
        if isinstance(m, torch.nn.Conv2d | torch.nn.ConvTranspose2d):
            m.reset_parameters()
    torch.save(net.state_dict(), path)


def scene(h: int, w: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.full((h, w, 3), 200, np.uint8)
    for _ in range(4):
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        color = tuple(int(c) for c in rng.integers(0, 255, 3))
        cv2.circle(img, (x, y), int(rng.integers(4, 12)), color, -1)
    return img


def tiny_translator_and_scenes(tmp_path, n: int, ngf: int = 4):
    """(a resnet_6blocks at 32 px saved as ours, a folder of n scenes f0.png, f1.png, ...).
    ngf 4 takes the torch path (channels off the native vectors), 16 the torch-free engine."""
    from sketchify.translate.checkpoints import PreprocessConfig, save_translator

    cfg = GeneratorConfig("resnet_6blocks", ngf, "batch", 3, 1)
    torch.manual_seed(0)
    ckpt = tmp_path / "t.safetensors"
    save_translator(ckpt, build_generator(cfg), cfg, preprocess=PreprocessConfig(load_size=32))
    src = tmp_path / "in"
    src.mkdir()
    for i in range(n):
        cv2.imwrite(str(src / f"f{i}.png"), scene(30, 40, i))
    return ckpt, src


def test_export_then_translate_end_to_end(tmp_path, capsys):
    pth = tmp_path / "latest_net_G.pth"
    write_photosketch_pth(pth)
    ours = tmp_path / "tiny.safetensors"
    assert main(["translate", "--export", str(ours), "--translator", str(pth)]) == 0
    assert "resnet_9blocks, ngf 4, norm batch, 3->1" in capsys.readouterr().out
    assert load_translator(ours).generator.ngf == 4

    src = tmp_path / "in"
    src.mkdir()
    a, b = scene(40, 52, 1), scene(33, 30, 2)
    cv2.imwrite(str(src / "a.png"), cv2.cvtColor(a, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(src / "b.jpg"), cv2.cvtColor(b, cv2.COLOR_RGB2BGR))
    (src / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really")
    (src / "empty.jpg").write_bytes(b"")
    out = tmp_path / "out"
    args = [
        "translate",
        str(src / "a.png"),
        str(src / "broken.png"),
        str(src / "empty.jpg"),
        str(src / "b.jpg"),
        "--out",
        str(out),
        "--translator",
        str(ours),
        "--precision",
        "fp32",
        "--batch-size",
        "2",
        "--threads",
        "1",
    ]
    assert main(args) == 3
    err = capsys.readouterr().err
    assert "broken.png" in err and "empty.jpg: empty file" in err
    assert err.count("error:") == 2  # cv2's assertion for an empty buffer has its own "error:"
    listed = [json.loads(line) for line in (out / "failures.jsonl").read_text().splitlines()]
    assert listed == [
        {"path": str(src / "broken.png"), "reason": "PNG without an IHDR header"},
        {"path": str(src / "empty.jpg"), "reason": "empty file"},
    ]
    assert sorted(p.name for p in out.iterdir()) == ["a.png", "b.png", "failures.jsonl"]

    sketch_a = cv2.imread(str(out / "a.png"), cv2.IMREAD_UNCHANGED)
    assert sketch_a.shape == (40, 52) and sketch_a.dtype == np.uint8
    b_decoded = cv2.cvtColor(cv2.imread(str(src / "b.jpg")), cv2.COLOR_BGR2RGB)
    expect = Translator.load(ours, precision="fp32", num_threads=1).translate([a, b_decoded])
    assert np.array_equal(sketch_a, expect[0])
    assert np.array_equal(cv2.imread(str(out / "b.png"), cv2.IMREAD_UNCHANGED), expect[1])

    # the .pth itself works as --translator too, with the same result; a directory expands
    out2 = tmp_path / "out2"
    (src / "broken.png").unlink()
    (src / "empty.jpg").unlink()
    assert (
        main(
            [
                "translate",
                str(src),
                "--out",
                str(out2),
                "--translator",
                str(pth),
                "--precision",
                "fp32",
                "--threads",
                "1",
                "--resize",  # agrees with the default here: no input shrinks more in height
                "bicubic-pillow12",
            ]
        )
        == 0
    )
    assert np.array_equal(cv2.imread(str(out2 / "a.png"), cv2.IMREAD_UNCHANGED), sketch_a)
    assert not (out2 / "failures.jsonl").exists()


def test_usage_errors(tmp_path, capsys):
    assert main(["translate", "x.png"]) == 2  # no --out
    assert main(["translate", "--export", str(tmp_path / "o.safetensors")]) == 2
    assert main(["translate", "x.png", "--out", str(tmp_path), "--batch-size", "0"]) == 2
    bad = tmp_path / "bad.pth"
    bad.write_bytes(b"garbage")
    assert main(["translate", "x.png", "--out", str(tmp_path), "--translator", str(bad)]) == 1
    assert f"{bad}: not a readable PyTorch checkpoint" in capsys.readouterr().err


def test_the_process_exits_fast_with_its_code_its_output_and_its_files(tmp_path):
    """``python -m sketchify translate`` ends with os._exit (FAST_EXIT): the exit code (3: one
    input failed), the summary line on a pipe and every sketch must still come out whole."""
    import os
    import subprocess
    import sys

    ckpt, src = tiny_translator_and_scenes(tmp_path, 3)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "sketchify", "translate", str(src), str(tmp_path / "missing.png")]
    proc = subprocess.run(
        [*cmd, "--out", str(out), "--translator", str(ckpt), "--threads", "1"],
        capture_output=True,
        text=True,
        timeout=120,
        env={k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"},  # a buffered pipe
    )
    assert proc.returncode == 3, proc.stderr
    assert "3 sketches" in proc.stdout and "1 inputs failed" in proc.stdout
    assert "missing.png: no such file" in proc.stderr
    for i in range(3):
        sketch = cv2.imread(str(out / f"f{i}.png"), cv2.IMREAD_UNCHANGED)
        assert sketch.shape == (30, 40) and sketch.dtype == np.uint8


def _kernels(ngf: int) -> str:
    """What a fast run of the tiny translator names in its provenance on this machine."""
    from sketchify.translate.backends.engine import supports

    k = native.kernels(8)
    if k is None:
        return "torch"
    return "native" if supports(GeneratorConfig("resnet_6blocks", ngf, "batch", 3, 1), k) else "engine"


@pytest.mark.parametrize("ngf", [4, 16])
def test_resume_keeps_sketches_made_the_same_way_and_remakes_the_rest(tmp_path, capsys, ngf):
    """--resume skips a sketch only when its PNG text says this translator, precision and
    preprocessing made it; the finished folder has the bytes of one uninterrupted run (on the
    torch path and on the torch-free engine)."""
    from PIL import Image

    ckpt, src = tiny_translator_and_scenes(tmp_path, 5, ngf)
    common = ["--translator", str(ckpt), "--threads", "1", "--batch-size", "2"]

    whole = tmp_path / "whole"
    assert main(["translate", str(src), "--out", str(whole), *common]) == 0
    made = json.loads(Image.open(whole / "f0.png").text["sketchify"])
    assert made["precision"] in ("fast", "bf16")  # what auto resolved to, never "auto"
    assert made.get("kernels", "n/a") == ("n/a" if made["precision"] == "bf16" else
                                          _kernels(ngf))  # fmt: skip
    assert made["translator_sha256"] == load_translator(ckpt).sha256

    out = tmp_path / "out"  # a run cut short: f0, f1 made; f2 by another precision; f3 torn
    two = [str(src / "f0.png"), str(src / "f1.png")]
    assert main(["translate", *two, "--out", str(out), *common]) == 0
    other = ["--precision", "fp32"]
    assert main(["translate", str(src / "f2.png"), "--out", str(out), *common, *other]) == 0
    (out / "f3.png").write_bytes((whole / "f3.png").read_bytes()[:60])
    kept = {name: (out / name).stat().st_mtime_ns for name in ("f0.png", "f1.png")}
    capsys.readouterr()

    assert main(["translate", str(src), "--out", str(out), *common, "--resume"]) == 0
    assert "3 sketches, 2 already there" in capsys.readouterr().out
    assert {name: (out / name).stat().st_mtime_ns for name in kept} == kept  # not rewritten
    for i in range(5):
        assert (out / f"f{i}.png").read_bytes() == (whole / f"f{i}.png").read_bytes(), i


@pytest.mark.parametrize("ngf", [4, 16])
def test_resume_still_refuses_a_name_that_a_skipped_input_took(tmp_path, capsys, ngf):
    ckpt, src = tiny_translator_and_scenes(tmp_path, 0, ngf)
    cv2.imwrite(str(src / "a.jpg"), scene(30, 40, 1))  # both want out/a.png; a.jpg sorts first
    cv2.imwrite(str(src / "a.png"), scene(30, 40, 2))
    out = tmp_path / "out"
    args = ["translate", str(src), "--out", str(out), "--translator", str(ckpt), "--threads", "1"]
    assert main(args) == 3
    first = (out / "a.png").read_bytes()
    capsys.readouterr()
    assert main([*args, "--resume"]) == 3  # a.jpg's sketch kept, a.png refused again
    assert "0 sketches, 1 already there" in capsys.readouterr().out
    assert (out / "a.png").read_bytes() == first
    assert "already written for" in (out / "failures.jsonl").read_text()
