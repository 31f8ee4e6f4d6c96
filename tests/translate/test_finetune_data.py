from pathlib import Path

import cv2
import numpy as np
import pytest

from sketchify.translate.data import (
    AugmentConfig,
    DataSource,
    PairedDataError,
    PairedTrainingSet,
    find_pairs,
    load_heldout,
    read_sketch,
    split_heldout,
)
from sketchify.translate.shape_pairs import draw_shape_pair, write_shape_pairs


def _png(path: Path, pixels: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), pixels)


def test_robot_layout_pairs_plain_and_numbered_sketches(tmp_path, caplog):
    img = np.full((20, 30, 3), 128, np.uint8)
    sk = np.full((20, 30), 255, np.uint8)
    _png(tmp_path / "images" / "kitchen.png", img)
    _png(tmp_path / "images" / "desk.jpg", img)
    _png(tmp_path / "images" / "desk_01.png", img)  # an image whose own name looks numbered
    _png(tmp_path / "images" / "lonely.png", img)
    _png(tmp_path / "sketches" / "kitchen.png", sk)
    _png(tmp_path / "sketches" / "desk_01.png", sk)  # belongs to the image desk_01, not desk
    _png(tmp_path / "sketches" / "desk_02.png", sk)
    _png(tmp_path / "sketches" / "desk_03.png", sk)
    _png(tmp_path / "sketches" / "ghost_01.png", sk)
    layout, pairs = find_pairs(DataSource(tmp_path), source_index=2)
    assert layout == "robot"
    got = {p.name: ([s.name for s in p.sketches], p.image.name, p.source) for p in pairs}
    assert got == {
        "desk": (["desk_02.png", "desk_03.png"], "desk.jpg", 2),
        "desk_01": (["desk_01.png"], "desk_01.png", 2),
        "kitchen": (["kitchen.png"], "kitchen.png", 2),
    }
    assert "1 sketch(es) without an image, 1 image(s) without a sketch" in caplog.text


def test_contour_drawing_layout_has_several_sketches_per_image(tmp_path):
    names = write_shape_pairs(tmp_path, 3, size=32, stroke_widths=(1, 2, 3), layout="contour-drawing")
    (tmp_path / "list").mkdir()  # PhotoSketch's list files may be there; they are not needed
    layout, pairs = find_pairs(tmp_path)
    assert layout == "contour-drawing"
    assert [p.name for p in pairs] == names
    assert all(len(p.sketches) == 3 for p in pairs)
    assert pairs[0].sketches[0].parent == tmp_path / "sketch-rendered" / "width-5"


def test_data_argument_weights():
    assert DataSource.parse("runs/robot:3") == DataSource(Path("runs/robot"), 3.0)
    assert DataSource.parse("runs/robot") == DataSource(Path("runs/robot"), 1.0)
    assert DataSource.parse("C:data") == DataSource(Path("C:data"), 1.0)  # not a number: a path
    with pytest.raises(PairedDataError, match="positive"):
        DataSource.parse("runs/robot:0")


def test_bad_folders_give_one_line_errors_naming_the_file(tmp_path):
    with pytest.raises(PairedDataError, match="not a directory"):
        find_pairs(tmp_path / "missing")
    with pytest.raises(PairedDataError, match="expected images/ \\+ sketches/"):
        find_pairs(tmp_path)
    (tmp_path / "images").mkdir()
    (tmp_path / "sketches").mkdir()
    _png(tmp_path / "images" / "a.png", np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(PairedDataError, match="no image in images/ has a sketch"):
        find_pairs(tmp_path)
    _png(tmp_path / "sketches" / "a.png", np.zeros((8, 8), np.uint8))
    (tmp_path / "images" / "b.jpg").write_bytes(b"\xff\xd8\xff not really a jpeg")
    _png(tmp_path / "sketches" / "b_01.png", np.zeros((8, 8), np.uint8))
    _, pairs = find_pairs(tmp_path)
    with pytest.raises(PairedDataError) as err:
        load_heldout(pairs, 16)
    assert str(err.value) == f"{tmp_path / 'images' / 'b.jpg'}: cannot be read as an image"


def test_transparent_sketch_background_is_white(tmp_path):
    rgba = np.zeros((4, 4, 4), np.uint8)  # transparent black everywhere...
    rgba[1, 1] = (0, 0, 0, 255)  # ...but one opaque black stroke pixel
    _png(tmp_path / "s.png", rgba)
    gray = read_sketch(tmp_path / "s.png")
    assert gray[1, 1] == 0
    assert gray[0, 0] == 255 and gray.shape == (4, 4)


def _marker_pair(tmp_path: Path) -> None:
    """An image with a bright dot off-centre; its two sketches have a black dot in the same place."""
    image = np.full((64, 64, 3), 40, np.uint8)
    cv2.circle(image, (18, 22), 3, (250, 250, 250), -1)
    sketch = np.full((64, 64), 255, np.uint8)
    cv2.circle(sketch, (18, 22), 3, 0, -1)
    _png(tmp_path / "images" / "marker.png", image)
    _png(tmp_path / "sketches" / "marker_01.png", sketch)
    _png(tmp_path / "sketches" / "marker_02.png", sketch)


def _centroid(weights: np.ndarray) -> np.ndarray:
    ys, xs = np.mgrid[: weights.shape[0], : weights.shape[1]]
    total = weights.sum()
    return np.array([(xs * weights).sum() / total, (ys * weights).sum() / total])


def test_augmentation_moves_image_and_sketches_together(tmp_path):
    _marker_pair(tmp_path)
    _, pairs = find_pairs(tmp_path)
    cfg = AugmentConfig(load_size=72, fine_size=64, max_rotate_deg=15, color_jitter=0.1)
    train = PairedTrainingSet(pairs, [1.0], cfg)
    seen = []
    for step in range(40):
        batch = train.batch(seed=7, step=step, batch_size=2)
        assert batch.image.shape == (2, 3, 64, 64) and batch.refs.shape == (2, 2, 64, 64)
        for b in range(2):
            brightness = (batch.image[b].mean(0).numpy() + 1) / 2  # (S, S) in [0, 1]
            ink = (1 - batch.refs[b].numpy()) / 2  # (L, S, S): 1 where black
            spot = np.clip(brightness - 0.5, 0, None)
            c_img = _centroid(spot)
            for k in range(2):
                assert np.abs(_centroid(ink[k]) - c_img).max() < 0.5
            seen.append(c_img)
    seen = np.array(seen)
    assert seen[:, 0].max() - seen[:, 0].min() > 20  # flips send the dot across the frame
    assert seen[:, 1].std() > 1.0  # crops and rotations move it too


def test_batches_are_a_function_of_seed_and_step(tmp_path):
    write_shape_pairs(tmp_path, 6, size=32)
    _, pairs = find_pairs(tmp_path)
    cfg = AugmentConfig(load_size=36, fine_size=32)
    a = PairedTrainingSet(pairs, [1.0], cfg).batch(seed=1, step=5, batch_size=3)
    b = PairedTrainingSet(pairs, [1.0], cfg).batch(seed=1, step=5, batch_size=3)
    c = PairedTrainingSet(pairs, [1.0], cfg).batch(seed=1, step=6, batch_size=3)
    assert a.names == b.names
    assert a.image.equal(b.image) and a.refs.equal(b.refs)
    assert not a.image.equal(c.image)
    assert a.image.min() >= -1 and a.image.max() <= 1


def test_sketches_are_not_colour_jittered(tmp_path):
    write_shape_pairs(tmp_path, 2, size=32)
    _, pairs = find_pairs(tmp_path)
    train = PairedTrainingSet(pairs, [1.0], AugmentConfig(32, 32, crop_rotate_prob=0, flip=False, color_jitter=0.5))
    batch = train.batch(seed=0, step=0, batch_size=2)
    clean = load_heldout(pairs, 32)
    by_name = {d.name: d for d in clean}
    for b, name in enumerate(batch.names):
        expect = by_name[name].sketches.astype(np.float32) / 127.5 - 1
        assert np.allclose(batch.refs[b].numpy(), expect, atol=1e-6)
        image = (batch.image[b].permute(1, 2, 0).numpy() + 1) * 127.5
        assert np.abs(image - by_name[name].image).mean() > 2  # the image itself was jittered


def test_heldout_split_is_stable_by_name(tmp_path):
    write_shape_pairs(tmp_path / "a", 40, size=16)
    _, pairs = find_pairs(tmp_path / "a")
    train, held = split_heldout(pairs, 0.2)
    assert 3 <= len(held) <= 16 and len(train) + len(held) == 40
    assert not {p.name for p in train} & {p.name for p in held}
    _, held_reversed = split_heldout(pairs[::-1], 0.2)
    assert [p.name for p in held_reversed] == [p.name for p in held]
    subset = pairs[:25]  # dropping pairs moves no remaining pair across the split
    _, held_subset = split_heldout(subset, 0.2)
    assert {p.name for p in held_subset} == {p.name for p in held} & {p.name for p in subset}
    # a tiny folder still gives one pair to the held-out split, and keeps one for training
    tiny_train, tiny_held = split_heldout(pairs[:2], 0.1)
    assert len(tiny_train) == 1 and len(tiny_held) == 1
    _, capped = split_heldout(pairs, 0.5, max_scored=4)
    assert len(capped) == 4


def test_weights_mix_sources(tmp_path):
    write_shape_pairs(tmp_path / "a", 4, size=16)
    write_shape_pairs(tmp_path / "b", 4, size=16, seed=1)
    pairs = find_pairs(tmp_path / "a", 0)[1] + [
        p.__class__(f"b{p.name}", p.image, p.sketches, 1) for p in find_pairs(tmp_path / "b", 1)[1]
    ]
    train = PairedTrainingSet(pairs, [1.0, 3.0], AugmentConfig(16, 16))
    from_b = sum(name.startswith("b") for step in range(100) for name in train.batch(0, step, 4).names)
    assert 0.68 < from_b / 400 < 0.82  # 3:1 weights -> 75% from b


def test_textured_shape_pairs_change_the_picture_never_the_sketch():
    plain = draw_shape_pair(np.random.default_rng(3), size=48, stroke_widths=(1, 3))
    textured = draw_shape_pair(np.random.default_rng(3), size=48, stroke_widths=(1, 3), textured=True)
    assert np.array_equal(plain.sketches, textured.sketches)  # outlines come from the labels
    assert np.abs(plain.image.astype(int) - textured.image.astype(int)).mean() > 10


def test_shape_pairs_outline_what_is_visible():
    pair = draw_shape_pair(np.random.default_rng(3), size=48, stroke_widths=(1, 3))
    assert pair.image.shape == (48, 48, 3) and pair.sketches.shape == (2, 48, 48)
    thin, thick = (pair.sketches == 0).sum(axis=(1, 2))
    assert 0 < thin < thick < 48 * 48 / 2
    # strokes sit where the image changes colour
    grad = np.abs(np.diff(pair.image.astype(int), axis=1)).sum(-1)
    assert grad[pair.sketches[0][:, 1:] == 0].mean() > 3 * grad.mean()
