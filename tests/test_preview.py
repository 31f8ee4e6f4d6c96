import cv2
import numpy as np
import pytest

from sketchify.cli import main
from sketchify.goals.augment import make_goal
from sketchify.pipeline import AugmentConfig, GoalConfig, Pipeline
from sketchify.relabel import preview
from sketchify.shards import ShardSample, shard_name, write_manifest, write_shard

H, W = 48, 64  # 4:3 camera -> 160 x 120 tiles


def frame(t, n):
    """A block sliding right over a table: frame t of n, uint8 RGB."""
    img = np.full((H, W, 3), (190, 170, 140), np.uint8)
    img[32:] = (110, 80, 60)
    x = 6 + t * (W - 22) // max(n - 1, 1)
    cv2.rectangle(img, (x, 18), (x + 12, 32), (210, 40, 40), -1)
    return img


def jpeg(rgb):
    return cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))[1].tobytes()


def png(rgb):
    return cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))[1].tobytes()


def sample(key, kind, n=5):
    frames = [frame(t, n) for t in range(n)]
    goal = frames[-1]
    sketch = 255 - cv2.Canny(cv2.cvtColor(goal, cv2.COLOR_RGB2GRAY), 40, 120)
    g = make_goal(goal, sketch, 0, key, GoalConfig(mix={kind: 1.0}), AugmentConfig())
    meta = {"id": key, "frames": n, "goal": {"index": n - 1, "kind": g.kind, "params": g.params}}
    return ShardSample(
        key=key,
        meta=meta,
        goal=jpeg(goal),
        sketch=png(g.image),
        actions=np.zeros((n, 3), np.float32),
        timestamps=np.arange(n, dtype=np.int64) * 100_000_000,
        obs=tuple(("jpg", jpeg(f)) for f in frames),
    )


@pytest.fixture
def shards(tmp_path):
    """A relabel output: two shards (2 + 1 episodes) and a manifest."""
    out = tmp_path / "out"
    out.mkdir()
    groups = [[sample("ep_a", "line"), sample("ep_b", "sobel")], [sample("ep_c", "color")]]
    infos = [write_shard(out / shard_name(i), group) for i, group in enumerate(groups)]
    entries = [{**info.to_dict(), "recordings": [], "failures": []} for info in infos]
    pipeline = Pipeline().to_dict()
    write_manifest(
        out,
        {
            "version": 1,
            "tool": "test",
            "config": {
                "pipeline": pipeline,
                "seed": 0,
                "episodes_per_shard": 2,
                "precision": "fp32",
            },
            "seed": 0,
            "translator": {"path": None, "sha256": None},
            "inputs": [],
            "planned_shards": 2,
            "complete": True,
            "shards": entries,
        },
    )
    return out


def read_png(path):
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


@pytest.fixture
def no_translator(monkeypatch):
    monkeypatch.setattr(preview, "load_translator", lambda *args: None)


def test_contact_sheet_has_a_row_per_episode_and_six_columns(shards, tmp_path, no_translator):
    dest = tmp_path / "grid.png"
    assert main(["preview", str(shards), "--out", str(dest)]) == 0
    sheet = read_png(dest)
    tw, th = 160, 120
    assert (sheet.shape[1], sheet.shape[0]) == preview.sheet_size(3, tw, th)
    assert sheet.shape[1] == preview.GAP + 6 * (tw + preview.GAP)
    # The header row has text in every column.
    for c in range(6):
        x = preview.GAP + c * (tw + preview.GAP)
        header = sheet[: preview.HEADER_H, x : x + tw]
        assert (header.max(axis=2) > 150).sum() > 20, preview.COLUMNS[c]
    # No stray temp file beside the sheet.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["grid.png", "out"]


def test_n_limits_rows_across_shards(shards, tmp_path, no_translator):
    dest = tmp_path / "two.png"
    assert main(["preview", str(shards), "--n", "2", "--out", str(dest)]) == 0
    sheet = read_png(dest)
    assert (sheet.shape[1], sheet.shape[0]) == preview.sheet_size(2, 160, 120)
    dest = tmp_path / "big.png"
    assert main(["preview", str(shards), "--n", "1", "--tile", "200", "--out", str(dest)]) == 0
    assert read_png(dest).shape[:2][::-1] == preview.sheet_size(1, 200, 150)


def tile_at(sheet, row, col, tw=160, th=120):
    x = preview.GAP + col * (tw + preview.GAP)
    y = preview.HEADER_H + row * (th + preview.GAP)
    return sheet[y : y + th, x : x + tw]


def test_tiles_show_frame_goal_stored_sketch_and_fallbacks(shards, no_translator):
    samples, manifest = preview.read_samples(shards, 16)
    assert [s.key for s in samples] == ["ep_a", "ep_b", "ep_c"]
    rows = preview.build_rows(samples, [None] * 3, preview.augment_config(manifest))
    assert [r.kind for r in rows] == ["line", "sobel", "color"]
    a, b, c = rows
    # Without T: the stored sketch stands in for its own kind's column, the other reads n/a.
    assert a.notes[3:5] == ("stored", "n/a") and a.tiles[4] is None
    assert b.notes[3:5] == ("n/a", "n/a")
    assert c.notes[3:5] == ("n/a", "stored")
    assert np.array_equal(c.tiles[4], c.tiles[2])
    # First frame and goal differ (the block moved); Sobel is dark on white.
    assert np.abs(a.tiles[0].astype(int) - a.tiles[1].astype(int)).max() > 100
    sobel = a.tiles[5]
    assert np.median(sobel) == 255 and sobel.min() < 80
    sheet = preview.draw_sheet(rows)
    # The goal tile is the goal letterboxed to 160 x 120 (same aspect: the whole tile).
    goal_tile = tile_at(sheet, 0, 1)
    want = cv2.resize(samples[0].goal_rgb(), (160, 120), interpolation=cv2.INTER_LINEAR)
    assert np.abs(goal_tile.astype(int) - want.astype(int)).mean() < 3


def test_translator_columns_use_the_translation(shards):
    """With a sketch per goal, the line column is that sketch and the colour column is coloured."""
    samples, manifest = preview.read_samples(shards, 16)
    sketches = [
        255 - cv2.Canny(cv2.cvtColor(s.goal_rgb(), cv2.COLOR_RGB2GRAY), 40, 120) for s in samples
    ]
    rows = preview.build_rows(samples, sketches, preview.augment_config(manifest))
    for row, sk in zip(rows, sketches, strict=True):
        assert row.notes[3:5] == ("", "")
        assert np.array_equal(row.tiles[3][:, :, 0], sk)
        colour = row.tiles[4].astype(int)
        assert (colour[:, :, 0] - colour[:, :, 2]).max() > 40  # the red block tints it


def test_errors(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["preview", str(empty), "--out", str(tmp_path / "g.png")]) == 1
    assert "no samples" in capsys.readouterr().err
    assert main(["preview", str(tmp_path / "nope"), "--out", str(tmp_path / "g.png")]) == 1
    assert main(["preview", str(empty), "--n", "0", "--out", str(tmp_path / "g.png")]) == 2
    assert not (tmp_path / "g.png").exists()


def test_missing_output_directory_is_named(shards, tmp_path, no_translator, capsys):
    dest = tmp_path / "no" / "such" / "g.png"
    assert main(["preview", str(shards), "--out", str(dest)]) == 1
    assert "does not exist" in capsys.readouterr().err


def test_undecodable_goal_names_the_sample(tmp_path, no_translator, capsys):
    out = tmp_path / "out"
    out.mkdir()
    good = sample("ep_bad", "line")
    bad = ShardSample(
        key=good.key,
        meta=good.meta,
        goal=b"\xff\xd8\xff not a jpeg",
        sketch=good.sketch,
        actions=good.actions,
        timestamps=good.timestamps,
        obs=good.obs,
    )
    write_shard(out / shard_name(0), [bad])
    assert main(["preview", str(out), "--out", str(tmp_path / "g.png")]) == 1
    assert "sample 'ep_bad'" in capsys.readouterr().err
    assert not (tmp_path / "g.png").exists()


@pytest.fixture
def tiny_translator(tmp_path):
    """A real (untrained, tiny) translator checkpoint: pix2pix ResNet, 4 filters, 32 px."""
    import torch

    from sketchify.translate import (
        GeneratorConfig,
        PreprocessConfig,
        build_generator,
        save_translator,
    )

    torch.manual_seed(0)
    cfg = GeneratorConfig(arch="resnet_6blocks", ngf=4)
    path = tmp_path / "tiny.safetensors"
    return save_translator(
        path, build_generator(cfg), cfg, preprocess=PreprocessConfig(load_size=32)
    )


def test_sheet_with_a_real_translator(shards, tmp_path, tiny_translator):
    from sketchify.goals.augment import goal_variants
    from sketchify.shards import read_manifest
    from sketchify.translate import Translator

    dest = tmp_path / "grid.png"
    rows, size = preview.contact_sheet(shards, dest, translator=tiny_translator, num_threads=1)
    sheet = read_png(dest)
    assert rows == 3 and size == (sheet.shape[1], sheet.shape[0]) == preview.sheet_size(3, 160, 120)
    # The line and colour columns are T(goal) and its colourisation, as relabel's T (fp32) gives.
    t = Translator.load(tiny_translator, precision="fp32", num_threads=1)
    samples, manifest = preview.read_samples(shards, 3)
    for r, s in enumerate(samples):
        goal = s.goal_rgb()
        v = goal_variants(goal, t.translate([goal])[0], preview.augment_config(manifest))
        assert np.array_equal(tile_at(sheet, r, 3), preview._tile(v["line"], 160, 120))
        assert np.array_equal(tile_at(sheet, r, 4), preview._tile(v["color"], 160, 120))
    # Without --translator, the manifest's translator is used.
    manifest = read_manifest(shards)
    manifest["translator"] = {"path": str(tiny_translator), "sha256": t.sha256}
    write_manifest(shards, manifest)
    assert preview.load_translator(None, manifest, 1).sha256 == t.sha256
