"""`sketchify distill`: a student learns the teacher's sketches; its checkpoint works as T."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from sketchify.cli import main
from sketchify.errors import ConfigError
from sketchify.translate.checkpoints import PreprocessConfig, load_translator, save_translator
from sketchify.translate.distill import DistillConfig, distill, parse_student, split
from sketchify.translate.generators import GeneratorConfig, build_generator
from sketchify.translate.translator import Translator


def _teacher(path):
    """A resnet teacher at 32 px, torch's default init: structured, image-dependent strokes; its
    last bias lifted so that ~12% of the pixels are strokes, as in a line drawing."""
    cfg = GeneratorConfig("resnet_6blocks", 8, "batch", 3, 1)
    torch.manual_seed(0)
    net = build_generator(cfg)
    for m in net.modules():
        if isinstance(m, torch.nn.Conv2d | torch.nn.ConvTranspose2d):
            m.reset_parameters()
    net.model[-2].bias.data += 0.45
    return save_translator(path, net, cfg, preprocess=PreprocessConfig(load_size=32))


def _images(root, n=16):
    root.mkdir()
    rng = np.random.default_rng(0)
    for i in range(n):
        img = np.full((40, 48, 3), int(rng.integers(120, 220)), np.uint8)
        for _ in range(3):
            color = tuple(int(c) for c in rng.integers(0, 255, 3))
            center = (int(rng.integers(4, 44)), int(rng.integers(4, 36)))
            cv2.circle(img, center, int(rng.integers(3, 10)), color, -1)
        cv2.imwrite(str(root / f"im{i:02d}.png"), img)
    return root


def test_student_learns_the_teacher(tmp_path):
    teacher, images = _teacher(tmp_path / "t.safetensors"), _images(tmp_path / "img", n=24)
    # precision "fast", not auto: auto is bf16 on an AMX CPU, with other scores and records
    cfg = DistillConfig(teacher=str(teacher), out=str(tmp_path / "run"), images=(str(images),),
                        student="resnet_6blocks:4", steps=160, batch_size=4, crop=0, lr=3e-3,
                        eval_every=80, heldout_fraction=0.25, threads=1, precision="fast")  # fmt: skip
    result = distill(cfg)
    first, last = result.rows[0], result.rows[-1]
    # observed (1 thread, Intel Xeon with AMX, the same on every run since frame names no longer
    # hold the tmp dir): loss 0.243 -> 0.219 (steps 1-80 -> 81-160), held-out F 0.72 -> 0.86;
    # before, the held-out set changed with the tmp dir and F ran 0.72-0.77 -> 0.81-0.83, once
    # under load only +0.04; the untrained student is mid-gray, "strokes" everywhere
    assert first["step"] == 0 and last["step"] == 160
    assert last["loss"] < result.rows[1]["loss"] < 0.5
    assert last["heldout_fscore"] > first["heldout_fscore"] + 0.05
    assert last["heldout_gray_diff"] < first["heldout_gray_diff"] - 3
    assert result.final["heldout_fscore"] == pytest.approx(last["heldout_fscore"])
    assert result.final["speedup"] > 0 and result.final["precision"] == "fast"
    # the student is our checkpoint: sketchify translate / relabel --translator load it
    ckpt = load_translator(result.student)
    assert ckpt.generator.ngf == 4 and ckpt.preprocess.load_size == 32
    assert ckpt.training["teacher_sha256"] == load_translator(teacher).sha256
    out = Translator.load(result.student, num_threads=1).translate([np.zeros((20, 30, 3), np.uint8)])
    assert out[0].shape == (20, 30)
    lines = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert lines[0]["precision"] == {"labels": "fast", "training": "fp32"}  # what ran, never auto
    assert lines[-1]["final"] is True
    grid = cv2.imread(str(tmp_path / "run" / "samples.png"))
    assert grid.shape[1] == 3 * 128 + 4 * 4  # input | teacher | student
    assert cv2.imread(str(tmp_path / "run" / "loss_curve.png")) is not None


def test_cli_is_deterministic_and_checks_its_arguments(tmp_path, capsys):
    teacher, images = _teacher(tmp_path / "t.safetensors"), _images(tmp_path / "img", n=4)
    args = ["distill", "--teacher", str(teacher), "--images", str(images), "--student",
            "resnet_6blocks:2", "--steps", "3", "--crop", "16", "--threads", "1"]  # fmt: skip
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    first = capsys.readouterr()
    assert "held-out F-score vs teacher" in first.out
    assert "distill: teacher labels" in first.err and "distill: student" in first.err  # progress bars
    assert main([*args, "--out", str(tmp_path / "b")]) == 0
    a, b = (load_translator(tmp_path / d / "student.safetensors") for d in "ab")
    assert a.training == b.training  # (safetensors orders its metadata keys as it likes)
    assert all(torch.equal(a.state_dict[k], b.state_dict[k]) for k in a.state_dict)
    assert main(["distill", "--teacher", str(teacher), "--out", str(tmp_path / "c")]) == 2
    assert "--images DIR... or --recordings IN..." in capsys.readouterr().err
    with pytest.raises(ConfigError, match="arch must be one of"):
        parse_student("vgg:3")


def test_heldout_split_is_by_name_and_never_empty():
    train, held = split([f"f{i}" for i in range(200)], 0.1)
    assert 5 < len(held) < 40 and len(train) + len(held) == 200
    assert list(split([f"f{i}" for i in range(200)], 0.1)[1]) == list(held)
    train, held = split(["a", "b"], 0.1)
    assert len(held) == 1 and len(train) == 1


def test_frame_names_do_not_depend_on_where_the_inputs_lie(tmp_path):
    """The split hashes names: the same images in another directory split the same way (with
    absolute paths as names, every pytest tmp dir gave another held-out set, and the learning
    test above scored other frames on every run)."""
    from sketchify.translate.distill import iter_inputs

    names = []
    for where in ("a", "b/deeper"):
        root = _images(tmp_path / where.replace("/", "_"), n=6)
        cfg = DistillConfig(teacher="unused", out=str(tmp_path / "run"), images=(str(root),))
        names.append([name for name, _ in iter_inputs(cfg)])
    assert names[0] == names[1] == [f"im{i:02d}.png" for i in range(6)]
    one = DistillConfig(teacher="unused", out=str(tmp_path / "run"), images=(str(tmp_path / "a" / "im03.png"),))
    assert [name for name, _ in iter_inputs(one)] == ["im03.png"]


def test_the_cli_default_student_is_the_library_default():
    from sketchify.cli import build_parser
    from sketchify.translate.distill import STUDENT_DEFAULT

    args = build_parser().parse_args(["distill", "--teacher", "t", "--images", "i", "--out", "o"])
    assert args.student == STUDENT_DEFAULT == DistillConfig(teacher="t", out="o", images=("i",)).student
