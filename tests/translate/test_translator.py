"""Translator inference: PhotoSketch semantics (per-image train-mode BN), batching, precision."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from cpu_fixtures import CPUS, fake_cpu

from sketchify.translate import translator as translator_mod
from sketchify.translate.checkpoints import PreprocessConfig, TranslatorCheckpoint
from sketchify.translate.errors import TranslatorError
from sketchify.translate.generators import GeneratorConfig, build_generator
from sketchify.translate.resample import resize_bicubic
from sketchify.translate.translator import Translator

# PIL 13.0 Image.fromarray(IMG).resize(size, Image.BICUBIC), channel 0, recorded once
IMG = ((np.arange(9 * 12 * 3).reshape(9, 12, 3) * 37) % 256).astype(np.uint8)
PIL_5x4 = [
    [100, 136, 114, 115, 152],
    [118, 132, 125, 121, 135],
    [107, 135, 136, 121, 148],
    [117, 141, 111, 122, 147],
]
PIL_17x13_ROW0 = [0, 49, 148, 235, 116, 108, 181, 58, 96, 133, 10, 62, 167, 243, 114, 123, 201]
PIL_17x13_ROW6 = [217, 122, 81, 174, 66, 53, 151, 245, 179, 117, 216, 120, 98, 182, 65, 79, 156]


def test_bicubic_matches_pil_bit_for_bit():
    small = resize_bicubic(IMG, 5, 4)  # shrink: kernel widened by the scale
    assert small.shape == (4, 5, 3)
    assert small[..., 0].tolist() == PIL_5x4
    assert int(small.astype(np.int64).sum()) == 7579  # all three channels
    big = resize_bicubic(IMG, 17, 13)  # enlarge
    assert big[0, :, 0].tolist() == PIL_17x13_ROW0 and big[6, :, 0].tolist() == PIL_17x13_ROW6
    assert int(big.astype(np.int64).sum()) == 83722
    gray = resize_bicubic(IMG[..., 0], 5, 4)
    assert gray.tolist() == PIL_5x4
    assert resize_bicubic(IMG, 12, 9) is not IMG and np.array_equal(resize_bicubic(IMG, 12, 9), IMG)


# a strong vertical shrink: Pillow >= 13 runs the vertical pass first, Pillow <= 12 never does
TALL = ((np.arange(20 * 8 * 3).reshape(20, 8, 3) * 53) % 256).astype(np.uint8)
PIL13_TALL_ROW2 = [143, 102, 208, 59, 131, 117, 138]
PIL12_TALL_ROW2 = [144, 102, 208, 59, 130, 117, 138]


def test_bicubic_pass_order_follows_the_pillow_version():
    new = resize_bicubic(TALL, 7, 4)
    old = resize_bicubic(TALL, 7, 4, "horizontal")
    assert new[2, :, 0].tolist() == PIL13_TALL_ROW2 and int(new.astype(np.int64).sum()) == 10696
    assert old[2, :, 0].tolist() == PIL12_TALL_ROW2 and int(old.astype(np.int64).sum()) == 10697
    with pytest.raises(ValueError, match="'vertical'"):
        resize_bicubic(TALL, 7, 4, "vertical")


def make_checkpoint(cfg: GeneratorConfig, load_size: int, seed: int = 0):
    torch.manual_seed(seed)
    net = build_generator(cfg)
    for m in net.modules():
        if isinstance(m, torch.nn.Conv2d | torch.nn.ConvTranspose2d):
            m.reset_parameters()  # torch's default init: outputs that vary more than pix2pix's
            m.weight.data *= 2
        if isinstance(m, torch.nn.BatchNorm2d):
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.3, 0.3)
            m.running_mean.uniform_(-1, 1)  # must not matter: PhotoSketch never calls .eval()
    state = {k: v.clone() for k, v in net.state_dict().items()}
    ckpt = TranslatorCheckpoint(
        "mem.safetensors", "0" * 64, cfg, PreprocessConfig(load_size), {}, state
    )
    return net, ckpt


def photosketch_reference(net: torch.nn.Module, img: np.ndarray, load_size: int) -> np.ndarray:
    """PhotoSketch test_pretrained.py for one image: train mode, batch of 1, truncation."""
    net.train()
    x = resize_bicubic(img, load_size, load_size)
    x = torch.from_numpy(x).permute(2, 0, 1).contiguous().float().div(255)
    x = x.sub(0.5).div(0.5)[None]
    with torch.no_grad():
        y = net(x)[0][0].numpy()
    out = ((y + 1) / 2.0 * 255.0).astype(np.uint8)
    return resize_bicubic(out, img.shape[1], img.shape[0])


def photos(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    sizes = [(40, 56), (32, 32), (61, 47), (48, 40), (36, 70)]
    out = []
    for i in range(n):
        h, w = sizes[i % len(sizes)]
        yy, xx = np.mgrid[0:h, 0:w]
        base = np.stack([np.sin(xx / (3 + c + i)) * np.cos(yy / (4 + i)) for c in range(3)], -1)
        noisy = 127 + 100 * base + rng.normal(0, 12, base.shape)
        out.append(np.clip(noisy, 0, 255).astype(np.uint8))
    return out


@pytest.mark.parametrize(
    ("cfg", "load_size"),
    [
        (GeneratorConfig("resnet_9blocks", 4, "batch", 3, 1), 32),
        (GeneratorConfig("resnet_6blocks", 4, "instance", 3, 1), 32),
        (GeneratorConfig("unet_128", 2, "batch", 3, 1), 128),
    ],
)
def test_equals_photosketch_reference_within_one_gray_level(cfg, load_size):
    net, ckpt = make_checkpoint(cfg, load_size)
    tr = Translator(ckpt, precision="fp32", num_threads=1, batch_size=3)
    imgs = photos(5)
    ours = tr.translate(imgs)
    for img, got in zip(imgs, ours, strict=True):
        ref = photosketch_reference(net, img, load_size)
        assert got.shape == img.shape[:2] and got.dtype == np.uint8
        diff = np.abs(got.astype(int) - ref)
        assert diff.max() <= 1
        assert diff.mean() < 0.01  # float noise only flips the odd truncation
        assert ref.std() > 1  # a real image, not a constant


def test_running_statistics_play_no_part():
    cfg = GeneratorConfig("resnet_6blocks", 4, "batch", 3, 1)
    _, ckpt = make_checkpoint(cfg, 32)
    a = Translator(ckpt, precision="fp32", num_threads=1).translate(photos(2))
    state = dict(ckpt.state_dict)
    for key in [k for k in state if k.endswith(("running_mean", "running_var"))]:
        state[key] = torch.rand_like(state[key]) + 5
    other = TranslatorCheckpoint(ckpt.path, ckpt.sha256, cfg, ckpt.preprocess, {}, state)
    b = Translator(other, precision="fp32", num_threads=1).translate(photos(2))
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def test_batched_equals_one_by_one_exactly_in_fp32():
    _, ckpt = make_checkpoint(GeneratorConfig("resnet_9blocks", 4, "batch", 3, 1), 32)
    imgs = photos(5)
    batched = Translator(ckpt, precision="fp32", num_threads=1, batch_size=4).translate(imgs)
    alone = [
        Translator(ckpt, precision="fp32", num_threads=1, batch_size=1).translate([im])[0]
        for im in imgs
    ]
    assert all(np.array_equal(x, y) for x, y in zip(batched, alone, strict=True))
    # a whole-batch forward (the CUDA path) still uses per-sample statistics, never the batch's:
    # pairing an image with a very different one moves it by float noise only
    whole = Translator(ckpt, precision="fp32", num_threads=1, batch_size=5, per_image_forward=False)
    mixed = whole.translate([imgs[0], np.zeros_like(imgs[0]), 255 - imgs[0]])[0]
    assert np.abs(mixed.astype(int) - alone[0]).max() <= 1


def test_bf16_is_close_to_fp32():
    _, ckpt = make_checkpoint(GeneratorConfig("resnet_6blocks", 4, "batch", 3, 1), 32)
    imgs = photos(3)
    fp32 = Translator(ckpt, precision="fp32", num_threads=1).translate(imgs)
    tr = Translator(ckpt, precision="bf16", num_threads=1, batch_size=3)
    assert tr.precision == "bf16" and tr.config["inference"]["precision"] == "bf16"
    bf16 = tr.translate(imgs)
    bf16_alone = [tr.translate([im])[0] for im in imgs]
    for a, b, c in zip(fp32, bf16, bf16_alone, strict=True):
        diff = np.abs(a.astype(int) - b)
        assert diff.mean() < 3 and diff.max() <= 40
        assert np.array_equal(b, c)  # per-image forward: batching changes nothing in bf16 either


def test_gray_and_rgba_inputs_and_bad_inputs():
    _, ckpt = make_checkpoint(GeneratorConfig("resnet_6blocks", 4, "batch", 3, 1), 32)
    tr = Translator(ckpt, precision="fp32", num_threads=1)
    rgb = photos(1)[0]
    gray = rgb[..., 1]
    as_rgb = np.repeat(gray[..., None], 3, axis=2)
    assert np.array_equal(tr.translate([gray])[0], tr.translate([as_rgb])[0])
    rgba = np.concatenate([rgb, np.full((*rgb.shape[:2], 1), 7, np.uint8)], axis=2)
    assert np.array_equal(tr.translate([rgba])[0], tr.translate([rgb])[0])
    with pytest.raises(TranslatorError, match="image 1: expected a uint8"):
        tr.translate([rgb, rgb.astype(np.float32)])
    with pytest.raises(TranslatorError, match=r"shape \(4, 4, 2\)"):
        tr.translate([np.zeros((4, 4, 2), np.uint8)])
    with pytest.raises(TranslatorError, match="'fp16'"):
        Translator(ckpt, precision="fp16")
    _, unet = make_checkpoint(GeneratorConfig("unet_128", 2, "batch", 3, 1), 64)
    with pytest.raises(TranslatorError, match="load_size 64 is not a multiple of 128"):
        Translator(unet)


def test_missing_default_checkpoint_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setattr(translator_mod, "DEFAULT_CHECKPOINT", tmp_path / "default.safetensors")
    with pytest.raises(TranslatorError, match="no bundled default translator"):
        Translator.load(None)


def test_auto_precision_follows_the_cpu(monkeypatch, tmp_path):
    fake_cpu(monkeypatch, tmp_path, CPUS["sapphire-rapids"])
    assert translator_mod.resolve_precision("auto", torch.device("cpu")) == "bf16"
    fake_cpu(monkeypatch, tmp_path, CPUS["epyc-avx2"])
    # emulated bf16 is slow: fp32 arithmetic with Winograd convs (test_winograd.py)
    assert translator_mod.resolve_precision("auto", torch.device("cpu")) == "fast"
    assert translator_mod.resolve_precision("fp32", torch.device("cpu")) == "fp32"
