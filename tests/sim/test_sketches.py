"""Ground-truth sketches draw the task's objects and never a pixel of the robot."""

import numpy as np
import pytest

pytest.importorskip("pybullet")

from sketchify.sim.scene import build_world, sample_scene
from sketchify.sim.sketches import (
    LINE_STYLES,
    STYLES,
    draw_sketch,
    scene_parts,
    seg_value,
    write_pairs,
)


def _scene_render(task="move_near", seed=1, size=128):
    scene = sample_scene(task, seed)
    world = build_world(scene, size)
    try:
        world.reset_robot((0.25, -0.05, 0.45))  # arm up but in view
        rgb, seg = world.render(segmentation=True)
        uids = {world.objects[i].uid for i in (scene.target, scene.reference) if i is not None}
        parts, robot = scene_parts(world, uids)
    finally:
        world.close()
    return rgb, seg, parts, robot, uids


@pytest.mark.parametrize("style", list(STYLES))
def test_sketch_has_target_contours_and_no_robot(style):
    rgb, seg, parts, robot, uids = _scene_render()
    sketch = draw_sketch(rgb, seg, parts, robot, STYLES[style], np.random.default_rng(0))
    gray = sketch if sketch.ndim == 2 else sketch.min(axis=2)
    ink = gray < 128
    robot_px = (seg & ((1 << 24) - 1)) == robot
    assert robot_px.any() and not (ink & robot_px).any()
    if STYLES[style].jitter == 0:
        import cv2

        for uid in uids:
            mask = (seg == seg_value(uid)).astype(np.uint8)
            ring = cv2.dilate(mask, np.ones((7, 7), np.uint8)).astype(bool) & ~cv2.erode(mask, np.ones((3, 3), np.uint8)).astype(bool)
            assert ink[ring].mean() > 0.08, f"{style}: object {uid} outline missing"
            inside = cv2.erode(mask, np.ones((9, 9), np.uint8)).astype(bool)
            if inside.any():
                assert ink[inside].mean() < 0.2


def test_pairs_layout(tmp_path):
    n = write_pairs(tmp_path, 2, LINE_STYLES[:2], seed=0, image_size=48, distractors=0)
    images = sorted(p.name for p in (tmp_path / "images").iterdir())
    sketches = sorted(p.name for p in (tmp_path / "sketches").iterdir())
    assert n == len(images) >= 1
    for name in images:
        stem = name[:-4]
        assert f"{stem}_00.png" in sketches and f"{stem}_01.png" in sketches


def test_randomized_pairs_change_the_picture_and_are_seeded(tmp_path):
    """Domain randomisation (camera, light, textures, clutter) is a seeded draw per scene; the
    sketch is still drawn from the segmentation: strokes, no texture."""
    plain, dr, again = tmp_path / "plain", tmp_path / "dr", tmp_path / "again"
    for out, fraction in ((plain, 0.0), (dr, 1.0), (again, 1.0)):
        write_pairs(out, 2, LINE_STYLES[:1], seed=0, image_size=48, distractors=0, randomize=fraction)
    names = sorted(p.name for p in (dr / "images").iterdir())
    assert names and names == sorted(p.name for p in (again / "images").iterdir())
    for sub in ("images", "sketches"):
        for p in (dr / sub).iterdir():
            assert p.read_bytes() == (again / sub / p.name).read_bytes()
    import cv2

    for name in set(names) & {p.name for p in (plain / "images").iterdir()}:
        a = cv2.imread(str(plain / "images" / name)).astype(int)
        b = cv2.imread(str(dr / "images" / name)).astype(int)
        assert np.abs(a - b).mean() > 10
        sketch = cv2.imread(str(dr / "sketches" / f"{name[:-4]}_00.png"), cv2.IMREAD_GRAYSCALE)
        assert 0 < (sketch < 128).mean() < 0.25  # strokes on white, not a picture
