import json
import math
from collections import Counter

import cv2
import numpy as np
import pytest

from sketchify.errors import ConfigError, SketchifyError
from sketchify.goals import augment
from sketchify.goals.augment import (
    AugmentError,
    apply_params,
    choose_kind,
    episode_rng,
    goal_variants,
    make_goal,
    needs_translator,
    sobel_sketch,
    stroke_thickness,
)
from sketchify.pipeline import GOAL_KINDS, AugmentConfig, GoalConfig

NO_DISTORTION = AugmentConfig(affine_p=0.0, perspective_p=0.0, stroke_p=0.0)
ALL_DISTORTIONS = AugmentConfig(affine_p=1.0, perspective_p=1.0, stroke_p=1.0)


def scene(h=64, w=80):
    """A small tabletop: a table edge, a red block, a green disc, a blue bar."""
    img = np.full((h, w, 3), (200, 180, 150), np.uint8)
    cv2.rectangle(img, (0, h * 2 // 3), (w - 1, h - 1), (120, 90, 60), -1)
    cv2.rectangle(img, (8, 24), (26, 46), (220, 30, 30), -1)
    cv2.circle(img, (55, 32), 10, (30, 160, 40), -1)
    cv2.rectangle(img, (40, 6), (74, 14), (40, 60, 200), -1)
    return img


def sketch_of(img):
    """A stand-in for T(goal): black 2-px outlines on white."""
    edges = cv2.Canny(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), 40, 120)
    return 255 - cv2.dilate(edges, np.ones((2, 2), np.uint8))


def dot_image(h, w, x, y, r=2):
    img = np.full((h, w), 255, np.uint8)
    cv2.circle(img, (x, y), r, 0, -1)
    return img


def centroid(gray, thresh=128):
    ys, xs = np.nonzero(gray < thresh)
    return float(xs.mean()), float(ys.mean())


def only(kind):
    return GoalConfig(mix={kind: 1.0})


# ------------------------------------------------------------------ draws


def test_episode_rng_depends_only_on_seed_id_stream():
    a = episode_rng(7, "ep_001", "affine").random(4)
    assert np.array_equal(a, episode_rng(7, "ep_001", "affine").random(4))
    assert not np.array_equal(a, episode_rng(8, "ep_001", "affine").random(4))
    assert not np.array_equal(a, episode_rng(7, "ep_002", "affine").random(4))
    assert not np.array_equal(a, episode_rng(7, "ep_001", "stroke").random(4))


def test_make_goal_same_inputs_same_bytes():
    img = scene()
    sk = sketch_of(img)
    for i in range(12):
        a = make_goal(img, sk, 3, f"ep{i}", GoalConfig(), ALL_DISTORTIONS)
        b = make_goal(img.copy(), sk.copy(), 3, f"ep{i}", GoalConfig(), ALL_DISTORTIONS)
        assert a.kind == b.kind and a.params == b.params
        assert a.image.tobytes() == b.image.tobytes()
        assert a.image.shape == img.shape and a.image.dtype == np.uint8


def test_different_ids_draw_differently():
    img, sk = scene(), sketch_of(scene())
    params = [
        make_goal(img, sk, 0, f"ep{i}", GoalConfig(), ALL_DISTORTIONS).params for i in range(20)
    ]
    angles = {p["affine"]["angle_deg"] for p in params}
    corners = {json.dumps(p["perspective"]) for p in params}
    assert len(angles) == 20 and len(corners) == 20
    assert len({p["kind"] for p in params}) > 1


def test_draws_do_not_depend_on_call_order():
    img, sk = scene(), sketch_of(scene())
    ids = [f"ep{i}" for i in range(10)]
    forward = {i: make_goal(img, sk, 5, i, GoalConfig(), ALL_DISTORTIONS) for i in ids}
    backward = {i: make_goal(img, sk, 5, i, GoalConfig(), ALL_DISTORTIONS) for i in reversed(ids)}
    for i in ids:
        assert forward[i].params == backward[i].params
        assert forward[i].image.tobytes() == backward[i].image.tobytes()


def test_kind_frequencies_follow_the_mix():
    mix = GoalConfig().mix  # line 0.4, color / sobel / image 0.2
    n = 2000
    counts = Counter(choose_kind(11, f"episode_{i:05d}", mix) for i in range(n))
    for kind in GOAL_KINDS:
        p = mix[kind]
        tolerance = 4 * math.sqrt(p * (1 - p) / n)  # 4 sigma: fails by chance ~1 in 15000
        assert abs(counts[kind] / n - p) < tolerance, (kind, counts)


def test_kind_ignores_mix_key_order_and_zero_weights():
    forward = GoalConfig(mix={"line": 1, "sobel": 1, "image": 0}).mix
    backward = {"image": 0.0, "sobel": 0.5, "line": 0.5}
    kinds = [choose_kind(1, f"e{i}", forward) for i in range(300)]
    assert kinds == [choose_kind(1, f"e{i}", backward) for i in range(300)]
    assert set(kinds) == {"line", "sobel"}


def test_kind_draw_independent_of_distortion_config():
    a = [
        make_goal(scene(), sketch_of(scene()), 2, f"e{i}", GoalConfig(), NO_DISTORTION).kind
        for i in range(30)
    ]
    b = [
        make_goal(scene(), sketch_of(scene()), 2, f"e{i}", GoalConfig(), ALL_DISTORTIONS).kind
        for i in range(30)
    ]
    assert a == b


def test_needs_translator():
    assert [needs_translator(k) for k in GOAL_KINDS] == [True, True, False, False]
    with pytest.raises(AugmentError, match="unknown goal kind"):
        needs_translator("pencil")


def test_probability_zero_means_never_one_means_always():
    img, sk = scene(), sketch_of(scene())
    for i in range(20):
        p = make_goal(img, sk, 0, f"e{i}", only("line"), NO_DISTORTION).params
        assert p["affine"] is None and p["perspective"] is None and p["stroke_px"] is None
        q = make_goal(img, sk, 0, f"e{i}", only("line"), ALL_DISTORTIONS).params
        assert q["affine"] is not None and q["perspective"] is not None
        assert q["stroke_px"] in (-1, 1, 2)  # 0 would be a no-op, so it is never drawn


def test_draws_stay_in_their_ranges():
    cfg = AugmentConfig(
        affine_p=1,
        rotation_deg=3,
        scale=(0.8, 0.9),
        shear_deg=2,
        translate=0.1,
        perspective_p=1,
        perspective=0.05,
        stroke_p=1,
        stroke_px=(1, 3),
    )
    draws = [augment.draw_params(0, f"e{i}", "sobel", cfg) for i in range(200)]
    for p in draws:
        a = p["affine"]
        assert abs(a["angle_deg"]) <= 3 and 0.8 <= a["scale"] <= 0.9 and abs(a["shear_deg"]) <= 2
        assert abs(a["tx"]) <= 0.1 and abs(a["ty"]) <= 0.1
        assert all(abs(c) <= 0.05 for corner in p["perspective"]["corners"] for c in corner)
    # ...and fill them: each value reaches the outer fifth of its range on both sides.
    spans = {
        "angle_deg": 3,
        "shear_deg": 2,
        "tx": 0.1,
        "ty": 0.1,
    }
    for name, r in spans.items():
        values = [p["affine"][name] for p in draws]
        assert min(values) < -0.8 * r and max(values) > 0.8 * r, name
    scales = [p["affine"]["scale"] for p in draws]
    assert min(scales) < 0.82 and max(scales) > 0.88
    corners = np.array([p["perspective"]["corners"] for p in draws])  # (N, 4, 2)
    assert (corners.min(axis=0) < -0.04).all() and (corners.max(axis=0) > 0.04).all()
    assert {p["stroke_px"] for p in draws} == {1, 2, 3}


def test_image_kind_has_no_stroke_draw():
    for i in range(20):
        assert augment.draw_params(0, f"e{i}", "image", ALL_DISTORTIONS)["stroke_px"] is None


# ------------------------------------------------------------------ distortions


def test_rotation_only_moves_a_marker_counter_clockwise():
    h, w = 61, 81
    cx, cy = (w - 1) / 2, (h - 1) / 2
    gray = dot_image(h, w, int(cx + 20), int(cy))
    cfg = AugmentConfig(
        affine_p=1,
        rotation_deg=40,
        scale=(1, 1),
        shear_deg=0,
        translate=0,
        perspective_p=0,
        stroke_p=0,
    )
    goal = np.full((h, w, 3), 128, np.uint8)
    for i in range(6):
        g = make_goal(goal, gray, 0, f"e{i}", only("line"), cfg)
        t = math.radians(g.params["affine"]["angle_deg"])
        # Counter-clockwise as displayed: with y pointing down, the dot goes up for t > 0.
        expect = (cx + 20 * math.cos(t), cy - 20 * math.sin(t))
        got = centroid(g.image[:, :, 0])
        assert math.dist(got, expect) < 1.0, (g.params, got, expect)


def test_translation_and_scale_move_a_marker():
    h, w = 60, 80
    gray = dot_image(h, w, 50, 20)
    params = {
        "kind": "line",
        "stroke_px": None,
        "perspective": None,
        "affine": {"angle_deg": 0.0, "scale": 1.0, "shear_deg": 0.0, "tx": 0.1, "ty": -0.1},
    }
    moved = apply_params(np.zeros((h, w, 3), np.uint8), gray, params, NO_DISTORTION)
    assert math.dist(centroid(moved[:, :, 0]), (58, 14)) < 0.6
    params["affine"].update(tx=0.0, ty=0.0, scale=0.5)
    cx, cy = (w - 1) / 2, (h - 1) / 2
    shrunk = apply_params(np.zeros((h, w, 3), np.uint8), gray, params, NO_DISTORTION)
    assert math.dist(centroid(shrunk[:, :, 0]), (cx + (50 - cx) / 2, cy + (20 - cy) / 2)) < 0.8


def test_shear_moves_rows_sideways():
    h, w = 61, 61
    gray = np.full((h, w), 255, np.uint8)
    gray[:, 30] = 0  # a vertical line through the centre
    params = {
        "kind": "line",
        "stroke_px": None,
        "perspective": None,
        "affine": {"angle_deg": 0.0, "scale": 1.0, "shear_deg": 20.0, "tx": 0.0, "ty": 0.0},
    }
    out = apply_params(np.zeros((h, w, 3), np.uint8), gray, params, NO_DISTORTION)[:, :, 0]
    k = math.tan(math.radians(20))
    for y in (5, 30, 55):
        x = np.nonzero(out[y] < 200)[0].mean()
        assert abs(x - (30 + k * (y - 30))) < 1.0


def test_perspective_keeps_size_and_moves_corners_as_drawn():
    h, w = 60, 80
    gray = dot_image(h, w, 10, 10)
    d = [[0.05, 0.05], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]  # top-left corner moves in
    params = {"kind": "sobel", "stroke_px": None, "affine": None, "perspective": {"corners": d}}
    out = apply_params(np.full((h, w, 3), 90, np.uint8), None, params, NO_DISTORTION)
    assert out.shape == (h, w, 3)
    line = apply_params(
        np.zeros((h, w, 3), np.uint8), gray, {**params, "kind": "line"}, NO_DISTORTION
    )
    # The dot near the moved corner follows the homography that takes the corners where drawn.
    m = augment.perspective_matrix(params["perspective"], w, h)
    corners = cv2.perspectiveTransform(np.float32([[[0, 0], [w - 1, 0]]]), m)[0]
    assert np.allclose(corners, [[0.05 * w, 0.05 * h], [w - 1, 0]], atol=1e-3)
    expect = cv2.perspectiveTransform(np.float32([[[10, 10]]]), m)[0, 0]
    assert expect[0] > 11 and expect[1] > 11  # moved in, towards the displaced corner
    assert math.dist(centroid(line[:, :, 0]), expect) < 0.8
    # A perspective draw through make_goal keeps the size too.
    cfg = AugmentConfig(affine_p=0, perspective_p=1, stroke_p=0)
    assert make_goal(scene(), sketch_of(scene()), 0, "e", only("line"), cfg).image.shape == (
        64,
        80,
        3,
    )


def test_stroke_thickness_dilates_and_thins():
    img = scene()
    sk = sketch_of(img)
    dark = int((sk < 128).sum())
    thicker = stroke_thickness(sk, 2)
    assert int((thicker < 128).sum()) > 1.5 * dark
    thinner = stroke_thickness(sk, -1)
    ink = lambda g: float((255 - g.astype(np.float64)).sum())  # noqa: E731
    assert ink(thinner) < ink(sk)
    # A 1-px line is made lighter, never erased.
    hair = np.full((20, 20), 255, np.uint8)
    hair[10, :] = 0
    faint = stroke_thickness(hair, -1)
    assert 0 < 255 - int(faint[10, 5]) < 255 and faint[0, 0] == 255
    # Through make_goal: the stroke draw is applied to the line sketch.
    cfg = AugmentConfig(affine_p=0, perspective_p=0, stroke_p=1, stroke_px=(2, 2))
    g = make_goal(img, sk, 0, "e", only("line"), cfg)
    assert g.params["stroke_px"] == 2
    assert np.array_equal(g.image[:, :, 0], thicker)


def test_border_fill_white_for_sketches_replicate_for_image():
    h, w = 40, 40
    params = {
        "stroke_px": None,
        "perspective": None,
        "affine": {"angle_deg": 0.0, "scale": 0.5, "shear_deg": 0.0, "tx": 0.0, "ty": 0.0},
    }
    dark = np.full((h, w, 3), 30, np.uint8)
    img = apply_params(dark, None, {**params, "kind": "image"}, NO_DISTORTION)
    assert img.max() == 30  # no white frame around the shrunk photo
    sketch = np.full((h, w), 0, np.uint8)  # all ink
    line = apply_params(dark, sketch, {**params, "kind": "line"}, NO_DISTORTION)
    assert (line[0, 0] == 255).all() and (line[20, 20] == 0).all()


# ------------------------------------------------------------------ kinds


def test_sobel_edges_lie_on_the_square_border():
    img = np.full((64, 64, 3), 230, np.uint8)
    img[16:48, 16:48] = 40
    s = sobel_sketch(img)
    assert s.shape == (64, 64) and s.dtype == np.uint8
    edge = s < 128
    ys, xs = np.nonzero(edge)
    assert edge.sum() > 4 * 28
    # Every dark pixel is within 2 px of the square's outline...
    dist = np.minimum.reduce([abs(xs - 15.5), abs(xs - 47.5), abs(ys - 15.5), abs(ys - 47.5)])
    assert dist.max() <= 2.0
    # ...and the inside and the outside are white.
    assert (s[24:40, 24:40] == 255).all() and (s[:8] == 255).all()


def test_sobel_of_a_flat_image_is_white_and_catches_colour_only_edges():
    assert (sobel_sketch(np.full((32, 32, 3), 77, np.uint8)) == 255).all()
    img = np.zeros((32, 32, 3), np.uint8)
    img[:, :16] = (200, 60, 60)  # red and green of nearly the same gray level
    img[:, 16:] = (60, 130, 60)
    s = sobel_sketch(img)
    assert (s[:, 15:17] < 128).all()


def test_color_sketch_strokes_take_the_image_colour():
    h, w = 48, 48
    img = np.zeros((h, w, 3), np.uint8)
    img[:, :24] = (220, 30, 30)  # red left half
    img[:, 24:] = (30, 30, 220)  # blue right half
    sk = np.full((h, w), 255, np.uint8)
    sk[:, 8:11] = 0  # a stroke on the red side
    sk[:, 37:40] = 0  # a stroke on the blue side
    for wash in (0.0, 0.35):
        cfg = AugmentConfig(affine_p=0, perspective_p=0, stroke_p=0, color_wash=wash)
        g = make_goal(img, sk, 0, "e", only("color"), cfg)
        out = g.image.astype(int)
        red_stroke, blue_stroke = out[24, 9], out[24, 38]
        assert red_stroke[0] > 2 * red_stroke[2] and blue_stroke[2] > 2 * blue_stroke[0]
        paper = out[24, 16]
        assert paper.sum() > red_stroke.sum() + 150  # strokes stay darker than the paper
        if wash == 0.0:
            assert (paper == 255).all()
        else:
            assert paper[0] > paper[2]  # the wash is tinted by the goal's colour


def test_goal_variants():
    img = scene()
    sk = sketch_of(img)
    v = goal_variants(img, sk)
    assert list(v) == ["line", "color", "sobel", "image"]
    for a in v.values():
        assert a.shape == img.shape and a.dtype == np.uint8
    assert np.array_equal(v["image"], img)
    assert np.array_equal(v["line"][:, :, 1], sk)
    assert list(goal_variants(img, None)) == ["sobel", "image"]


def test_image_kind_is_the_goal_when_undistorted():
    img = scene()
    g = make_goal(img, None, 0, "e", only("image"), NO_DISTORTION)
    assert np.array_equal(g.image, img)


def test_sketch_at_another_size_is_resized_to_the_goal():
    img = scene(64, 80)
    g = make_goal(img, cv2.resize(sketch_of(img), (160, 128)), 0, "e", only("line"), NO_DISTORTION)
    assert g.image.shape == (64, 80, 3)


# ------------------------------------------------------------------ params and replay


@pytest.mark.parametrize("kind", GOAL_KINDS)
def test_params_are_json_and_replay_the_image(kind):
    img = scene()
    sk = sketch_of(img)
    cfg = AugmentConfig(affine_p=0.7, perspective_p=0.7, stroke_p=0.7)
    for i in range(8):
        g = make_goal(img, sk, 9, f"e{i}", only(kind), cfg)
        assert g.kind == kind == g.params["kind"]
        record = json.loads(json.dumps(g.params, allow_nan=False))
        assert record == g.params
        assert apply_params(img, sk, record, cfg).tobytes() == g.image.tobytes()


def test_missing_sketch_is_a_clear_error():
    for kind in ("line", "color"):
        with pytest.raises(AugmentError, match=f"'{kind}' needs the translator's sketch"):
            make_goal(scene(), None, 0, "e", only(kind), NO_DISTORTION)
    assert issubclass(AugmentError, SketchifyError)


def test_bad_inputs_are_refused():
    with pytest.raises(AugmentError, match="uint8"):
        make_goal(np.zeros((8, 8, 3), np.float32), None, 0, "e", only("image"), NO_DISTORTION)
    with pytest.raises(AugmentError, match="shape"):
        make_goal(scene(), np.zeros((4, 64, 80), np.uint8), 0, "e", only("line"), NO_DISTORTION)
    with pytest.raises(AugmentError, match="unknown goal kind"):
        apply_params(scene(), None, {"kind": "crayon"}, NO_DISTORTION)


def test_augment_config_checks_new_fields():
    with pytest.raises(ConfigError, match="color_wash"):
        AugmentConfig(color_wash=1.5)
    with pytest.raises(ConfigError, match="perspective"):
        AugmentConfig(perspective=-0.1)
