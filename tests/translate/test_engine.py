"""The torch-free engine: every layer on the native kernels, against torch's own modules."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch
from native_required import kernels8  # noqa: F401  (a fixture)
from torch.nn import functional as F

from sketchify.translate.backends import engine, native
from sketchify.translate.backends.engine import NativeTranslator, ResnetEngine, normalized, supports
from sketchify.translate.checkpoints import PreprocessConfig, save_translator
from sketchify.translate.errors import TranslatorError
from sketchify.translate.generators import GeneratorConfig, build_generator
from sketchify.translate.translator import Translator

K = native.kernels(8)
# fails (never skips) where the kernels should build and do not (native_required.py)
pytestmark = pytest.mark.usefixtures("kernels8")


def _net(norm: str = "batch", ngf: int = 16, dropout: bool = False, blocks: str = "resnet_6blocks"):
    cfg = GeneratorConfig(blocks, ngf, norm, 3, 1, dropout)
    torch.manual_seed(0)
    net = build_generator(cfg)
    for m in net.modules():
        if isinstance(m, torch.nn.Conv2d | torch.nn.ConvTranspose2d):
            m.reset_parameters()  # torch's init: outputs with structure, unlike N(0, 0.02)
            m.weight.data *= 2
        if isinstance(m, torch.nn.BatchNorm2d):
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.3, 0.3)
    net.train()  # train-mode BN on one image: PhotoSketch's per-sample norm
    for m in net.modules():
        if isinstance(m, torch.nn.Dropout):
            m.eval()  # off at inference
    return cfg, net


def _image(h: int, w: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.stack([np.sin(xx / (3 + c)) * np.cos(yy / 5) for c in range(3)], -1)
    return np.clip(127 + 100 * base + rng.normal(0, 12, base.shape), 0, 255).astype(np.uint8)


@pytest.mark.parametrize(
    ("norm", "dropout", "size"),
    [("batch", False, (36, 36)), ("instance", False, (40, 28)), ("batch", True, (34, 30))],
)
def test_engine_runs_the_generator_as_torch_does(norm, dropout, size):
    cfg, net = _net(norm, dropout=dropout)
    state = {k: v.numpy() for k, v in net.state_dict().items()}
    eng = ResnetEngine(state, cfg, K)
    x = normalized(_image(*size))
    with torch.no_grad():
        want = net(torch.from_numpy(x).permute(2, 0, 1)[None])[0].numpy()
    got = eng.forward(x)
    assert got.shape == want.shape  # sizes not multiples of 4 come out as torch's do
    assert np.abs(got - want).max() <= 2e-3  # Winograd's rounding, a tanh output in [-1, 1]
    assert np.array_equal(eng.forward(x), got)  # the thread's buffers leave nothing behind
    eng.forward(normalized(_image(20, 24, seed=3)))  # another size in between
    assert np.array_equal(eng.forward(x), got)


def test_direct_convs_match_torch():
    """conv_taps as a padded stride-1 7x7, a stride-2 3x3 and the four phases of a stride-2
    transposed conv (channels of one vector and of several panels, widths off the tiles)."""
    rng = np.random.default_rng(0)
    vw = K.width
    for cin, cout, h, w in ((3, vw, 13, 11), (vw, 3 * vw, 17, 9)):
        x = rng.standard_normal((1, cin, h, w)).astype(np.float32)
        w7 = rng.standard_normal((cout, cin, 7, 7)).astype(np.float32) * 0.1
        bias = rng.standard_normal(cout).astype(np.float32)
        conv = engine._conv(w7, bias, K)
        xp = np.ascontiguousarray(np.pad(x[0].transpose(1, 2, 0), ((3, 3), (3, 3), (0, 0))))
        y = np.zeros((h, w, cout), np.float32)
        conv.run(xp, 0, xp.shape[1] * cin, 1, y, [0], w * cout, cout, h, w)
        want = F.conv2d(torch.from_numpy(x), torch.from_numpy(w7), torch.from_numpy(bias), 1, 3)
        assert np.abs(y - want[0].permute(1, 2, 0).numpy()).max() <= 1e-4

        w3 = rng.standard_normal((cout, cin, 3, 3)).astype(np.float32) * 0.1
        conv = engine._conv(w3, None, K)
        xp = np.ascontiguousarray(np.pad(x[0].transpose(1, 2, 0), ((1, 1), (1, 1), (0, 0))))
        oh, ow = (h - 1) // 2 + 1, (w - 1) // 2 + 1
        y = np.zeros((oh, ow, cout), np.float32)
        conv.run(xp, 0, xp.shape[1] * cin, 2, y, [0], ow * cout, cout, oh, ow)
        want = F.conv2d(torch.from_numpy(x), torch.from_numpy(w3), None, 2, 1)
        assert np.abs(y - want[0].permute(1, 2, 0).numpy()).max() <= 1e-4

    cin, cout, h, w = 2 * vw, vw, 5, 7
    x = rng.standard_normal((1, cin, h, w)).astype(np.float32)
    wt = rng.standard_normal((cin, cout, 3, 3)).astype(np.float32) * 0.1
    bias = rng.standard_normal(cout).astype(np.float32)
    conv = engine._conv_transpose(wt, bias, K)
    xp = np.zeros((h + 1, w + 1, cin), np.float32)  # zeros below and right
    xp[:h, :w] = x[0].transpose(1, 2, 0)
    y = np.zeros((2 * h, 2 * w, cout), np.float32)
    bases = [(py * 2 * w + px) * cout for py in (0, 1) for px in (0, 1)]
    conv.run(xp, 0, (w + 1) * cin, 1, y, bases, 4 * w * cout, 2 * cout, h, w)
    want = F.conv_transpose2d(torch.from_numpy(x), torch.from_numpy(wt), torch.from_numpy(bias),
                              2, 1, 1)  # fmt: skip
    assert np.abs(y - want[0].permute(1, 2, 0).numpy()).max() <= 1e-4


@pytest.mark.parametrize(("k", "w"), [(7, 45), (7, 13), (7, 4), (5, 30)])
def test_few_output_conv_folds_its_reflection_padding(k, w):
    """conv_few: the sliding 7x7 in a row's middle, mirrored pixels at its edges, other k."""
    rng = np.random.default_rng(2)
    c, h, p = 2 * K.width, 11, k // 2
    x = rng.standard_normal((h, w, c)).astype(np.float32)
    wt = rng.standard_normal((2, c, k, k)).astype(np.float32) * 0.1
    bias = np.array([0.5, -0.25], np.float32)
    y = np.empty((2, h, w), np.float32)
    packed = np.ascontiguousarray(wt.transpose(0, 2, 3, 1))
    K.conv_few(x=x, h=h, w=w, c=c, weight=packed, k=k, cout=2, p=p, bias=bias, y=y)
    xt = F.pad(torch.from_numpy(x).permute(2, 0, 1)[None], (p, p, p, p), mode="reflect")
    want = F.conv2d(xt, torch.from_numpy(wt), torch.from_numpy(bias))[0].numpy()
    assert np.abs(y - want).max() <= 1e-4


def test_winograd_filters_are_float64_rounded_once():
    from sketchify.translate.backends.winograd import transformed_filters

    w = torch.randn(2 * K.panel, 24, 3, 3)
    for panel in (K.panel, None):
        got = engine.winograd_filters(w.numpy(), K, panel)
        want = transformed_filters(w.double(), 8, panel).float().numpy()
        assert got.shape == want.shape
        assert np.abs(got - want).max() <= 4e-7 * np.abs(want).max()


def test_what_the_engine_refuses():
    ok = GeneratorConfig("resnet_9blocks", 64, "batch", 3, 1)
    assert supports(ok, K) is None
    assert "not a ResNet" in supports(GeneratorConfig("unet_256", 64, "batch", 3, 1), K)
    assert "per-sample norms" in supports(GeneratorConfig("resnet_9blocks", 64, "none", 3, 1), K)
    assert "vectors" in supports(GeneratorConfig("resnet_9blocks", 4, "batch", 3, 1), K)
    assert "native kernels" in supports(ok, None)


def _saved(tmp_path, norm="batch", blocks="resnet_6blocks", resize="bicubic"):
    cfg, net = _net(norm, blocks=blocks)
    path = tmp_path / f"t_{norm}_{blocks}.safetensors"
    save_translator(path, net, cfg, preprocess=PreprocessConfig(36, resize), training={})
    return path


@pytest.mark.parametrize("resize", ["bicubic", "bicubic-pillow12"])
def test_native_translator_gives_the_translators_bits(tmp_path, resize):
    path = _saved(tmp_path, resize=resize)
    lite = NativeTranslator.load(path, precision="fast", num_threads=2)
    assert lite is not None and lite.kernels == "engine"
    full = Translator.load(path, precision="fast", num_threads=2)
    assert full.kernels == "engine"
    images = [_image(40, 56), _image(33, 31, 2), _image(90, 30, 4)[:, :, 0], _image(36, 36, 5)]
    got, want = lite.translate(images), full.translate(images)
    assert [g.shape for g in got] == [im.shape[:2] for im in images]
    assert all(np.array_equal(g, w) for g, w in zip(got, want, strict=True))
    exact = Translator.load(path, precision="fp32", num_threads=1).translate(images)
    diffs = [np.abs(g.astype(int) - e) for g, e in zip(got, exact, strict=True)]
    assert max(d.max() for d in diffs) <= 2 and np.mean([d.mean() for d in diffs]) <= 0.05
    assert lite.config == full.config and lite.sha256 == full.sha256


def test_native_translator_leaves_what_it_cannot_run_to_translator(tmp_path, monkeypatch):
    path = _saved(tmp_path)
    for precision in ("fp32", "bf16"):
        assert NativeTranslator.load(path, precision=precision) is None
    assert NativeTranslator.load(path, precision="fast", device="cuda") is None
    assert NativeTranslator.load(_saved(tmp_path, "none"), precision="fast") is None
    _, net = _net()
    extra = dict(net.state_dict(), **{"model.99.weight": torch.zeros(1)})  # not the generator's
    torch.save(extra, tmp_path / "extra.pth")
    assert NativeTranslator.load(tmp_path / "extra.pth", precision="fast") is None
    with pytest.raises(TranslatorError, match="unexpected key"):
        Translator.load(tmp_path / "extra.pth", precision="fast")

    class Code:  # a pickle that would run code: refused here, and by torch.load(weights_only)
        def __reduce__(self):
            return (print, ("ran",))

    torch.save({"model.1.weight": Code()}, tmp_path / "code.pth")
    assert NativeTranslator.load(tmp_path / "code.pth", precision="fast") is None
    with pytest.raises(TranslatorError, match=r"code\.pth"):
        Translator.load(tmp_path / "code.pth", precision="fast")
    (tmp_path / "bad.safetensors").write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json}")
    assert NativeTranslator.load(tmp_path / "bad.safetensors", precision="fast") is None
    # a header that does not describe its weights: Translator's load words the refusal
    from safetensors.numpy import load_file, save_file

    from sketchify.translate.configs import read_metadata

    meta = read_metadata(path)
    tensors = load_file(str(path))
    tensors["model.4.weight"] = tensors["model.4.weight"][:, :8].copy()
    save_file(tensors, str(tmp_path / "off.safetensors"), metadata=meta)
    assert NativeTranslator.load(tmp_path / "off.safetensors", precision="fast") is None
    with pytest.raises(TranslatorError, match=r"off\.safetensors"):
        Translator.load(tmp_path / "off.safetensors", precision="fast")
    monkeypatch.setattr(engine, "kernels", lambda m: None)  # SKETCHIFY_NATIVE=0, no compiler
    assert NativeTranslator.load(path, precision="fast") is None


@pytest.mark.parametrize("kind", ["safetensors", "legacy pth"])
def test_translate_command_runs_without_torch(tmp_path, kind):
    """``sketchify translate`` on a ResNet checkpoint (ours, or a torch 0.4-era ``.pth``) with
    ``fast``: torch is never imported, and the sketches are the ones Translator makes (same
    bits, provenance names the engine)."""
    import cv2

    path = _saved(tmp_path)
    if kind != "safetensors":
        _, net = _net()
        path = tmp_path / "latest_net_G.pth"
        torch.save(net.state_dict(), path, _use_new_zipfile_serialization=False)
    src = tmp_path / "in"
    src.mkdir()
    for i in range(3):
        cv2.imwrite(str(src / f"im{i}.png"), _image(40 + 4 * i, 48, i)[:, :, ::-1])
    out = tmp_path / "out"
    code = (
        "import sys\nfrom sketchify.cli import main\n"
        f"rc = main(['translate', {str(src)!r}, '--out', {str(out)!r}, '--translator', "
        f"{str(path)!r}, '--precision', 'fast'])\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\nsys.exit(rc)\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "native engine" in run.stdout
    full = Translator.load(path, precision="fast", num_threads=1)
    for i in range(3):
        rgb = cv2.cvtColor(cv2.imread(str(src / f"im{i}.png")), cv2.COLOR_BGR2RGB)
        sketch = cv2.imread(str(out / f"im{i}.png"), cv2.IMREAD_GRAYSCALE)
        assert np.array_equal(sketch, full.translate([rgb])[0])
    from sketchify.translate.files import sketch_provenance as _png_text

    assert '"kernels":"engine"' in _png_text(out / "im0.png")


@pytest.mark.parametrize("zipped", [True, False])
def test_native_translator_reads_photosketch_pth_files(tmp_path, zipped):
    """A PhotoSketch-layout state dict (its blocks' Dropout moves their second conv to .6/.7),
    saved by torch in the zip format or the legacy one (torch 0.4-1.5, PhotoSketch's own file),
    read without torch: the same sketches as Translator's torch.load path."""
    import re

    _, net = _net()
    state = {}
    for key, value in net.state_dict().items():
        m = re.match(r"^(model\.\d+\.conv_block)\.([56])\.(.+)$", key)
        state[f"{m.group(1)}.{int(m.group(2)) + 1}.{m.group(3)}" if m else key] = value
    path = tmp_path / "latest_net_G.pth"
    torch.save({"module." + k: v for k, v in state.items()}, path,
               _use_new_zipfile_serialization=zipped)  # fmt: skip
    lite = NativeTranslator.load(path, precision="fast", num_threads=2)
    full = Translator.load(path, precision="fast", num_threads=2)
    assert lite is not None and full.kernels == "engine"
    images = [_image(40, 56), _image(33, 31, 2)]
    got, want = lite.translate(images), full.translate(images)
    assert all(np.array_equal(g, w) for g, w in zip(got, want, strict=True))
    assert lite.config == full.config and lite.sha256 == full.sha256


def test_bare_safetensors_weights_are_read_as_a_state_dict(tmp_path):
    """Weights someone converted themselves (no header): the architecture from the keys, as
    Translator's load infers it, and the same sketches."""
    from safetensors.numpy import save_file

    _, net = _net()
    path = tmp_path / "bare.safetensors"
    save_file({k: v.numpy() for k, v in net.state_dict().items()}, str(path))
    lite = NativeTranslator.load(path, precision="fast", num_threads=1)
    full = Translator.load(path, precision="fast", num_threads=1)
    assert lite is not None and lite.config == full.config
    image = _image(36, 36)
    assert np.array_equal(lite.translate([image])[0], full.translate([image])[0])
