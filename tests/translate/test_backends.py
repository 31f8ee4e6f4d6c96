"""``--backend``: which backend runs, what the sketches record, the one line a fallback prints,
and ``translate_files`` called from Python."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from native_required import require_native
from PIL import Image
from test_translate_cli import tiny_translator_and_scenes

from sketchify.cli import main
from sketchify.translate.backends import load_backend
from sketchify.translate.errors import TranslatorError
from sketchify.translate.files import TranslateFiles, translate_files


def _made_by(path) -> dict:
    return json.loads(Image.open(path).text["sketchify"])


def test_each_backend_runs_and_its_sketches_say_which(tmp_path, capsys):
    require_native(8)
    ckpt, src = tiny_translator_and_scenes(tmp_path, 2, ngf=16)  # a generator the engine runs
    common = ["--translator", str(ckpt), "--threads", "1", "--precision", "fast"]
    ran = {}
    for backend in ("auto", "native", "torch"):
        out = tmp_path / backend
        assert main(["translate", str(src), "--out", str(out), *common, "--backend", backend]) == 0
        ran[backend] = _made_by(out / "f0.png")["kernels"]
        assert ran[backend] in capsys.readouterr().out.replace("native engine", "engine").replace(
            "torch kernels", "torch"
        )
    assert ran == {"auto": "engine", "native": "engine", "torch": "torch"}
    a, b = (np.asarray(Image.open(tmp_path / k / "f0.png")) for k in ("native", "torch"))
    assert np.abs(a.astype(int) - b).max() <= 2  # fast's tolerance: the same sketch, rounded apart


def test_native_where_it_cannot_run_is_an_error_naming_why(tmp_path, capsys):
    ckpt, src = tiny_translator_and_scenes(tmp_path, 1, ngf=16)
    args = ["translate", str(src), "--out", str(tmp_path / "o"), "--translator", str(ckpt)]
    assert main([*args, "--backend", "native", "--precision", "fp32"]) == 1
    assert "--backend native: runs precision fast only, not fp32" in capsys.readouterr().err
    with pytest.raises(TranslatorError, match="backend must be one of auto, torch, native"):
        load_backend("onnx", ckpt)


def test_translate_files_from_python(tmp_path):
    ckpt, src = tiny_translator_and_scenes(tmp_path, 2)
    heard = []
    run = TranslateFiles(inputs=(str(src), str(tmp_path / "nope.jpg")), out=str(tmp_path / "o"),
                         translator=str(ckpt), threads=1)  # fmt: skip
    result = translate_files(run, on_error=lambda p, r: heard.append((p, r)), progress=False)
    assert (result.written, result.kept) == (2, 0)
    assert result.failed == ((str(tmp_path / "nope.jpg"), "no such file"),) and heard == list(
        result.failed
    )
    lines = (tmp_path / "o" / "failures.jsonl").read_text().splitlines()
    assert [json.loads(x) for x in lines] == [{"path": str(tmp_path / "nope.jpg"),
                                              "reason": "no such file"}]  # fmt: skip
    again = translate_files(TranslateFiles(inputs=(str(src),), out=str(tmp_path / "o"),
                                           translator=str(ckpt), threads=1, resume=True),
                            progress=False)  # fmt: skip
    assert (again.written, again.kept, again.failed) == (0, 2, ())
    assert not (tmp_path / "o" / "failures.jsonl").exists()  # a clean run removes the old one
    with pytest.raises(TranslatorError, match="batch_size 0: must be at least 1"):
        TranslateFiles(inputs=(), out="o", batch_size=0)


def test_without_a_working_compiler_translate_says_so_once_and_succeeds(tmp_path):
    """CC=false: the kernels cannot be built; one stderr line names why and what runs instead,
    and the sketches are still made (exit 0)."""
    ckpt, src = tiny_translator_and_scenes(tmp_path, 2, ngf=16)
    env = {**os.environ, "CC": "false", "XDG_CACHE_HOME": str(tmp_path / "cache")}
    env.pop("SKETCHIFY_NATIVE", None)  # the kernels asked for, as by default
    cmd = [sys.executable, "-m", "sketchify", "translate", str(src), "--out", str(tmp_path / "o"),
           "--translator", str(ckpt), "--threads", "1", "--precision", "fast"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr
    lines = [x for x in proc.stderr.splitlines() if "native kernels" in x]
    assert len(lines) == 1, proc.stderr
    assert "false failed (exit 1)" in lines[0], lines[0]
    assert lines[0].endswith("the torch fast path runs instead")
    assert "2 sketches (fast, torch kernels" in proc.stdout
