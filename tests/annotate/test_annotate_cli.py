"""``sketchify annotate`` as a process: prints its URL, serves, stops on Ctrl+C; usage errors."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import urllib.request

import pytest
from annotate_fixtures import write_scene

from sketchify.cli import main


def _default_sigint() -> None:
    # A test run started in the background (``cmd &``) inherits SIGINT ignored, and so would
    # the server: Ctrl+C as a user sends it needs the default disposition.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(*args: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "sketchify", "annotate", *args], stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"},
        preexec_fn=_default_sigint,
    )  # fmt: skip
    line = proc.stdout.readline()
    match = re.search(r"(http://127\.0\.0\.1:\d+/)", line)
    if match is None:
        proc.kill()
        raise AssertionError(f"no URL printed: {line!r} {proc.communicate()}")
    return proc, match[1]


def test_serves_until_interrupted_and_reports_skipped_images(tmp_path):
    write_scene(tmp_path / "in" / "ok.png")
    (tmp_path / "in" / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    proc, url = _start(str(tmp_path / "in"), "--out", str(tmp_path / "out"), "--annotator", "ann")
    try:
        with urllib.request.urlopen(url + "api/items", timeout=10) as r:
            assert [it["name"] for it in json.load(r)] == ["ok"]
        with urllib.request.urlopen(url + "api/config", timeout=10) as r:
            assert json.load(r) == {"annotator": "ann", "mode": "line", "count": 1}
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
    assert proc.returncode == 3  # served, but an input failed
    assert f"skipped {tmp_path / 'in' / 'broken.png'}: PNG without an IHDR header" in err
    assert "stopped" in out
    assert (tmp_path / "out" / "drafts" / "ann").is_dir()


@pytest.mark.parametrize(("argv", "code", "message"), [
    (["--out", "o"], 2, "give IMAGE... or --from-shards OUT"),
    (["x.png", "--from-shards", "s", "--out", "o"], 2, "give IMAGE... or --from-shards OUT"),
    (["x.png", "--out", "o", "--annotator", "a b"], 2, "annotator 'a b' must be"),
    (["x.png", "--out", "o", "--port", "70000"], 2, "--port 70000"),
    (["missing.png", "--out", "o"], 1, "no image to sketch (all failed)"),
    (["--from-shards", "nowhere", "--out", "o"], 1, "nowhere"),
])
def test_usage_and_input_errors_are_one_line(tmp_path, capsys, monkeypatch, argv, code, message):
    monkeypatch.chdir(tmp_path)
    assert main(["annotate", *argv]) == code
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("sketchify annotate: error: ") and message in err[-1], err


def test_a_busy_port_is_one_line(tmp_path, capsys):
    import socket

    write_scene(tmp_path / "a.png")
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        code = main(["annotate", str(tmp_path / "a.png"), "--out", str(tmp_path / "o"), "--port", str(port)])
    assert code == 1
    assert f"cannot listen on 127.0.0.1:{port}" in capsys.readouterr().err
