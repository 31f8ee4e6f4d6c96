"""Shards: deterministic tar writer, reader, webdataset compatibility, atomicity."""

from __future__ import annotations

import hashlib
import io
import json
import tarfile

import cv2
import numpy as np
import pytest

from sketchify.shards import (
    ShardError,
    ShardSample,
    ShardWriter,
    encode_npy,
    open_shards,
    read_manifest,
    read_shard,
    write_manifest,
    write_shard,
)
from sketchify.shards.manifest import MANIFEST_VERSION


def _image(seed: int, ext: str, size: int = 32) -> bytes:
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 255, (size, size, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(f".{ext}", img)
    assert ok
    return buf.tobytes()


def _sample(
    key: str, t: int = 3, seed: int = 0, state: bool = True, ext: str = "jpg"
) -> ShardSample:
    rng = np.random.default_rng(seed)
    return ShardSample(
        key=key,
        meta={"id": key, "frames": t, "note": "é"},
        goal=_image(seed + 100, "jpg"),
        sketch=_image(seed + 200, "png"),
        actions=rng.standard_normal((t, 11)).astype(np.float32),
        timestamps=np.arange(t, dtype=np.int64) * 100_000_000 + 1_700_000_000_000_000_000,
        obs=tuple((ext, _image(seed * 10 + i, ext)) for i in range(t)),
        state=rng.standard_normal((t, 7)).astype(np.float32) if state else None,
    )


def _samples() -> list[ShardSample]:
    return [
        _sample("ep_b", 3, 1),
        _sample("ep-a", 12, 2, state=False, ext="png"),
        _sample("c", 1, 3),
    ]


def _same(a: ShardSample, b: ShardSample) -> None:
    assert a.key == b.key and a.meta == b.meta and a.goal == b.goal and a.sketch == b.sketch
    assert a.obs == b.obs
    assert a.actions.dtype == b.actions.dtype and np.array_equal(a.actions, b.actions)
    assert a.timestamps.dtype == np.int64 and np.array_equal(a.timestamps, b.timestamps)
    assert (a.state is None) == (b.state is None)
    if a.state is not None:
        assert np.array_equal(a.state, b.state)


def test_round_trip(tmp_path):
    samples = _samples()
    info = write_shard(tmp_path / "shard-000000.tar", samples)
    assert info.episodes == 3 and info.steps == 16 and info.keys == ("ep_b", "ep-a", "c")
    data = (tmp_path / "shard-000000.tar").read_bytes()
    assert info.bytes == len(data) and info.sha256 == hashlib.sha256(data).hexdigest()
    back = list(read_shard(tmp_path / "shard-000000.tar"))
    assert len(back) == 3
    for a, b in zip(samples, back, strict=True):
        _same(a, b)
    assert list(tmp_path.iterdir()) == [tmp_path / "shard-000000.tar"]  # no temp left


def test_same_samples_same_bytes(tmp_path):
    write_shard(tmp_path / "a.tar", _samples())
    write_shard(tmp_path / "b.tar", _samples())
    assert (tmp_path / "a.tar").read_bytes() == (tmp_path / "b.tar").read_bytes()
    write_shard(tmp_path / "c.tar", [_sample("ep_b", 3, 2)])
    assert (tmp_path / "a.tar").read_bytes() != (tmp_path / "c.tar").read_bytes()


def test_tar_headers_fixed_and_members_sorted(tmp_path):
    write_shard(tmp_path / "s.tar", _samples())
    with tarfile.open(tmp_path / "s.tar") as tar:
        infos = tar.getmembers()
    for info in infos:
        assert (info.mtime, info.uid, info.gid, info.mode, info.uname, info.gname) == (
            0,
            0,
            0,
            0o644,
            "",
            "",
        )
    names = [i.name for i in infos]
    by_key: dict[str, list[str]] = {}
    for n in names:
        by_key.setdefault(n.split(".")[0], []).append(n)
    assert list(by_key) == ["ep_b", "ep-a", "c"]  # samples in write order, each contiguous
    for group in by_key.values():
        assert group == sorted(group)
    assert "ep-a.obs.0011.png" in names and "c.obs.0000.jpg" in names and "c.state.npy" in names
    assert "ep-a.state.npy" not in names


def test_npy_is_deterministic_and_plain():
    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    assert encode_npy(a) == encode_npy(a.copy()) == encode_npy(np.asfortranarray(a))
    assert np.array_equal(np.load(io.BytesIO(encode_npy(a)), allow_pickle=False), a)


@pytest.mark.parametrize("key", ["a/b", "..", "a.b", "", "ep 1", "../x", "é"])
def test_unsafe_keys_rejected(key):
    with pytest.raises(ShardError, match="not safe"):
        _sample(key)


def test_duplicate_key_rejected_and_no_half_shard(tmp_path):
    with pytest.raises(ShardError, match="duplicate"), ShardWriter(tmp_path / "s.tar") as w:
        w.write(_sample("a"))
        w.write(_sample("a"))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("where", ["write", "fsync"])
def test_write_error_names_shard_and_leaves_nothing(tmp_path, monkeypatch, where):
    from sketchify.shards import writer

    path = tmp_path / "shard-000007.tar"
    calls = {"n": 0}
    real_write = writer._HashingFile.write

    def full_write(self, data):  # the disk fills after a few writes
        calls["n"] += 1
        if calls["n"] > 3:
            raise OSError(28, "No space left on device")
        return real_write(self, data)

    def full_fsync(fd):
        raise OSError(28, "No space left on device")

    if where == "write":
        monkeypatch.setattr(writer._HashingFile, "write", full_write)
    else:
        monkeypatch.setattr(writer.os, "fsync", full_fsync)
    with pytest.raises(ShardError, match=r"shard-000007\.tar.*No space left"):
        write_shard(path, _samples())
    monkeypatch.undo()
    assert list(tmp_path.iterdir()) == []


def _manifest(info) -> dict:
    return {
        "version": MANIFEST_VERSION,
        "tool": "test",
        "config": {"pipeline": {}, "seed": 0, "episodes_per_shard": 4, "precision": "fp32"},
        "seed": 0,
        "translator": {"path": None, "sha256": None},
        "inputs": [],
        "planned_shards": 1,
        "complete": True,
        "shards": [{**info.to_dict(), "recordings": [], "failures": []}],
    }


def test_open_shards_verifies_against_manifest(tmp_path):
    info = write_shard(tmp_path / "shard-000000.tar", _samples())
    write_manifest(tmp_path, _manifest(info))
    assert read_manifest(tmp_path)["shards"][0]["sha256"] == info.sha256
    assert [s.key for s in open_shards(tmp_path)] == ["ep_b", "ep-a", "c"]
    data = bytearray((tmp_path / "shard-000000.tar").read_bytes())
    data[700] ^= 1
    (tmp_path / "shard-000000.tar").write_bytes(bytes(data))
    with pytest.raises(ShardError, match="sha256 differs"):
        list(open_shards(tmp_path))
    assert len(list(open_shards(tmp_path, verify=False))) == 3


def test_manifest_schema_enforced(tmp_path):
    info = write_shard(tmp_path / "shard-000000.tar", _samples())
    bad = _manifest(info)
    bad["shards"][0]["sha256"] = "nope"
    with pytest.raises(ShardError, match="invalid manifest"):
        write_manifest(tmp_path, bad)
    assert not (tmp_path / "manifest.json").exists()


def test_webdataset_reads_every_sample_exactly(tmp_path):
    wds = pytest.importorskip("webdataset")
    samples = _samples()
    write_shard(tmp_path / "shard-000000.tar", samples[:2])
    write_shard(tmp_path / "shard-000001.tar", samples[2:])
    urls = [str(tmp_path / "shard-000000.tar"), str(tmp_path / "shard-000001.tar")]
    raw = list(wds.WebDataset(urls, shardshuffle=False))
    assert [r["__key__"] for r in raw] == ["ep_b", "ep-a", "c"]
    for r, s in zip(raw, samples, strict=True):
        assert json.loads(r["meta.json"]) == s.meta
        assert r["goal.jpg"] == s.goal and r["sketch.png"] == s.sketch
        assert [r[f"obs.{i:04d}.{e}"] for i, (e, _) in enumerate(s.obs)] == [d for _, d in s.obs]

    # Default decoders (json, npy) plus OpenCV for images: PIL is not a dependency.
    def cv2_image(key, data):
        if key.rsplit(".", 1)[-1] in ("jpg", "png"):
            return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        return None

    decoded = list(wds.WebDataset(urls, shardshuffle=False).decode(cv2_image))
    for d, s in zip(decoded, samples, strict=True):
        assert d["meta.json"] == s.meta
        assert np.array_equal(d["actions.npy"], s.actions) and d["actions.npy"].dtype == np.float32
        assert np.array_equal(d["timestamps.npy"], s.timestamps)
        assert d["goal.jpg"].shape == (32, 32, 3)
        assert d[f"obs.{len(s) - 1:04d}.{s.obs[-1][0]}"].shape == (32, 32, 3)


def test_long_keys_use_deterministic_pax_headers(tmp_path):
    key = "k" * 150  # names over 100 bytes need a PAX header
    write_shard(tmp_path / "a.tar", [_sample(key)])
    write_shard(tmp_path / "b.tar", [_sample(key)])
    assert (tmp_path / "a.tar").read_bytes() == (tmp_path / "b.tar").read_bytes()
    (back,) = read_shard(tmp_path / "a.tar")
    _same(back, _sample(key))
    with tarfile.open(tmp_path / "a.tar") as tar:
        assert tar.pax_headers == {} and all(m.name.startswith(key) for m in tar)


def _tarfile_shard(path, samples) -> None:
    """The shard as Python's tarfile writes it (how ShardWriter wrote shards before shards.tar):
    PAX format, members in sorted order, mtime 0, mode 0644, no owners."""
    from sketchify.shards.writer import sample_members

    with tarfile.open(path, mode="w", format=tarfile.PAX_FORMAT) as tar:
        for sample in samples:
            for name, data in sorted(sample_members(sample)):
                info = tarfile.TarInfo(name)
                info.size, info.mtime, info.mode, info.uid, info.gid = len(data), 0, 0o644, 0, 0
                info.uname = info.gname = ""
                tar.addfile(info, io.BytesIO(data))


def test_shard_bytes_are_tarfiles(tmp_path):
    """shards.tar writes the bytes tarfile wrote (old shards and new ones are alike), long
    PAX names included; the members come in sorted order."""
    samples = [*_samples(), _sample("k" * 150)]
    write_shard(tmp_path / "ours.tar", samples)
    _tarfile_shard(tmp_path / "tarfile.tar", samples)
    assert (tmp_path / "ours.tar").read_bytes() == (tmp_path / "tarfile.tar").read_bytes()


def test_tar_headers_match_tarfile():
    from sketchify.shards.tar import member_header

    for name, size in (("a.meta.json", 0), ("k" * 90 + ".obs.0001.jpg", 12345), ("ü.png", 7), ("x" * 120, 1)):
        info = tarfile.TarInfo(name)
        info.size, info.mtime, info.mode, info.uid, info.gid = size, 0, 0o644, 0, 0
        info.uname = info.gname = ""
        assert member_header(name, size) == info.tobuf(tarfile.PAX_FORMAT, "utf-8", "surrogateescape")


def _cameras_sample(key: str = "two", t: int = 3) -> ShardSample:
    base = _sample(key, t)
    views = {"top": base.obs, "top-x": tuple(("png", _image(50 + i, "png")) for i in range(t))}
    meta = {**base.meta, "goal_camera": "top-x"}
    return ShardSample(key, meta, base.goal, base.sketch, base.actions, base.timestamps, (), base.state,
                       views=views, goal_camera="top-x")  # fmt: skip


def test_several_cameras_round_trip_in_member_order(tmp_path):
    sample = _cameras_sample()
    assert sample.obs == sample.views["top-x"]
    write_shard(tmp_path / "s.tar", [sample, _sample("one")])
    _tarfile_shard(tmp_path / "t.tar", [sample, _sample("one")])  # sorted names: the same bytes
    assert (tmp_path / "s.tar").read_bytes() == (tmp_path / "t.tar").read_bytes()
    two, one = read_shard(tmp_path / "s.tar")
    assert two.cameras == ("top-x", "top") and two.goal_camera == "top-x"  # member order: "-" < "."
    assert two.views == sample.views and two.obs == sample.views["top-x"]
    assert one.cameras == () and one.views == {} and one.obs == _sample("one").obs
    with tarfile.open(tmp_path / "s.tar") as tar:
        names = [m.name for m in tar if ".obs." in m.name and m.name.startswith("two.")]
    assert names == [*(f"two.obs.top-x.{i:04d}.png" for i in range(3)), *(f"two.obs.top.{i:04d}.jpg" for i in range(3))]
    assert np.array_equal(two.camera_frame_rgb("top-x", 1), cv2.imdecode(np.frombuffer(_image(51, "png"), np.uint8), cv2.IMREAD_COLOR)[..., ::-1])


def test_a_sample_with_both_frame_layouts_is_refused(tmp_path):
    from sketchify.shards.tar import archive_end, member

    sample = _cameras_sample()
    data = b"".join(member(f"two.{n}", d) for n, d in (
        ("actions.npy", encode_npy(sample.actions)), ("goal.jpg", sample.goal), ("meta.json", b"{}"),
        ("obs.0000.jpg", sample.obs[0][1]), ("obs.top.0000.jpg", sample.obs[0][1]),
        ("sketch.png", sample.sketch), ("timestamps.npy", encode_npy(sample.timestamps[:1])),
    ))  # fmt: skip
    (tmp_path / "bad.tar").write_bytes(data + archive_end(len(data)))
    with pytest.raises(ShardError, match="both of one camera and of named cameras"):
        list(read_shard(tmp_path / "bad.tar"))
