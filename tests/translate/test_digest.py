"""The checkpoint digest hashed ahead (on translate's I/O thread) and taken once by the load."""

from __future__ import annotations

import hashlib

from sketchify.translate import digest


def test_a_digest_hashed_ahead_is_taken_once(tmp_path, monkeypatch):
    path = tmp_path / "t.safetensors"
    path.write_bytes(b"x" * 3_000_000)
    want = hashlib.sha256(path.read_bytes()).hexdigest()
    digest.hash_ahead(path)
    calls = []
    real = digest._digest
    monkeypatch.setattr(digest, "_digest", lambda p: calls.append(p) or real(p))
    assert digest.file_sha256(path) == want and calls == []  # the one made ahead
    assert digest.file_sha256(path) == want and len(calls) == 1  # used once: hashed again


def test_a_file_changed_after_the_hash_ahead_is_hashed_again(tmp_path):
    path = tmp_path / "t.safetensors"
    path.write_bytes(b"old")
    digest.hash_ahead(path)
    path.write_bytes(b"newer bytes")
    assert digest.file_sha256(path) == hashlib.sha256(b"newer bytes").hexdigest()


def test_hashing_ahead_a_missing_file_leaves_the_error_to_the_load(tmp_path):
    before = dict(digest._ahead)
    digest.hash_ahead(tmp_path / "missing")  # no exception on the I/O thread
    assert digest._ahead == before
