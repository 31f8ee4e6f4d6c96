"""One ``auto``: translate, relabel, finetune-gan and train-policy resolve the same precision."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from cpu_fixtures import BASE, CPUS, EXPECTED, fake_cpu

from sketchify.hardware import (
    COMPUTE_TYPES,
    CpuFeatures,
    auto_compute,
    parse_cpuinfo,
    resolve_training_precision,
    resolve_translator_precision,
)
from sketchify.translate.checkpoints import PreprocessConfig, save_translator
from sketchify.translate.generators import GeneratorConfig, build_generator


def test_parse_cpuinfo_reads_the_flags_every_core_has():
    text = f"processor : 0\nflags : {CPUS['cooper-lake']}\n\nprocessor : 1\nflags : {BASE} avx2\n"
    assert parse_cpuinfo(text) == CpuFeatures(avx2=True)  # a feature of one core only: not used
    feats = parse_cpuinfo(f"flags : {CPUS['sapphire-rapids']}\n")
    assert feats.fast_bf16 and feats.isa == "amx_bf16"
    assert parse_cpuinfo(f"flags : {CPUS['xeon-avx512']}\n").isa == "avx512f"
    assert not parse_cpuinfo(f"flags : {CPUS['xeon-avx512']}\n").fast_bf16
    assert parse_cpuinfo("").isa == "baseline"


@pytest.mark.parametrize("cpu", sorted(CPUS))
def test_the_decision_follows_the_cpu(monkeypatch, tmp_path, cpu):
    fake_cpu(monkeypatch, tmp_path, CPUS[cpu])
    assert auto_compute("cpu") == EXPECTED[cpu]
    # the translator spells fp32 "fast" on CPUs: the same arithmetic, Winograd convs
    assert resolve_translator_precision("auto") == ("bf16" if EXPECTED[cpu] == "bf16" else "fast")
    assert resolve_training_precision("auto") == EXPECTED[cpu]
    assert resolve_translator_precision("fp32") == "fp32"  # explicit choices are kept
    assert resolve_training_precision("bf16") == "bf16"


def test_cuda_without_a_device_is_fp32():
    if torch.cuda.is_available():
        pytest.skip("a CUDA device is present; its answer is the hardware's")
    assert auto_compute("cuda") == "fp32"
    assert resolve_translator_precision("auto", "cuda:0") == "fp32"  # cuDNN, not Winograd


def test_bad_precisions_are_named():
    with pytest.raises(ValueError, match="'half'"):
        resolve_translator_precision("half")
    with pytest.raises(ValueError, match="'fast'"):
        resolve_training_precision("fast")  # a translator-only precision


def _translator(path: Path) -> Path:
    cfg = GeneratorConfig("resnet_6blocks", 4, "batch", 3, 1)
    torch.manual_seed(0)
    return save_translator(path, build_generator(cfg), cfg, preprocess=PreprocessConfig(32))


def _recording(directory: Path) -> Path:
    from sketchify.episodes.writer import RecordingWriter, default_path, header

    directory.mkdir(parents=True, exist_ok=True)
    path = default_path(directory, "ep", "mcap")
    start, layout = 1_700_000_000_000_000_000, {"dim": [{"label": "x", "size": 1, "stride": 1}]}
    with RecordingWriter(path, "mcap") as w:
        w.write("/instruction", "std_msgs/msg/String", start, {"data": "push"})
        for t in range(3):
            ns = start + t * 100_000_000
            img = np.full((32, 32, 3), 90 + 40 * t, np.uint8)
            cv2.circle(img, (8 + 6 * t, 16), 5, (20, 200, 40), -1)
            jpg = cv2.imencode(".jpg", img)[1].tobytes()
            msg = {"header": header(ns, "cam"), "format": "jpeg", "data": jpg}
            w.write("/camera/image/compressed", "sensor_msgs/msg/CompressedImage", ns, msg)
            w.write("/action", "std_msgs/msg/Float32MultiArray", ns + 1,
                    {"layout": layout, "data": np.array([t], np.float32)})  # fmt: skip
    return path


def _four_stages(tmp_path: Path) -> dict[str, str]:
    """What each of the four stages runs with ``auto``, read from what each one records."""
    import json

    from sketchify.policy.train import TrainConfig
    from sketchify.relabel import RelabelConfig, relabel
    from sketchify.shards import read_manifest
    from sketchify.translate.data import DataSource
    from sketchify.translate.finetune import FinetuneConfig, finetune
    from sketchify.translate.shape_pairs import write_shape_pairs
    from sketchify.translate.translator import Translator

    ckpt = _translator(tmp_path / "t.safetensors")
    got = {"translate": Translator.load(ckpt, num_threads=1).config["inference"]["precision"]}

    rec = _recording(tmp_path / "in")
    out = tmp_path / "relabel"
    relabel(RelabelConfig(inputs=(str(rec),), out=str(out), translator=str(ckpt),
                          progress=False, workers=1))  # fmt: skip
    got["relabel"] = read_manifest(out)["config"]["precision"]

    shapes = tmp_path / "shapes"
    write_shape_pairs(shapes, 6, size=32, seed=0, stroke_widths=(2,))
    run = tmp_path / "gan"
    finetune(FinetuneConfig(data=(DataSource(shapes),), out=run, arch="resnet_6blocks", ngf=4,
                            netD="patch", ndf=4, n_layers_D=1, steps=1, batch_size=1, load_size=36,
                            fine_size=32, checkpoint_every=1, heldout_fraction=0.2, sample_rows=1,
                            precision="auto"), progress=False)  # fmt: skip
    header = json.loads((run / "metrics.jsonl").read_text().splitlines()[0])
    got["finetune-gan"] = header["config"]["precision"]

    got["train-policy"] = TrainConfig(shards=("x",), out="y").resolved().precision
    return got


@pytest.mark.parametrize("cpu", ["sapphire-rapids", "epyc-avx2"])
def test_all_four_stages_resolve_the_same_precision(monkeypatch, tmp_path, cpu):
    fake_cpu(monkeypatch, tmp_path, CPUS[cpu])
    got = _four_stages(tmp_path)
    assert "auto" not in got.values()  # each records what ran
    assert {stage: COMPUTE_TYPES[p] for stage, p in got.items()} == dict.fromkeys(got, EXPECTED[cpu])


def test_this_machine_agrees_with_itself(tmp_path):
    """No fake flags: this CPU's own answer, the same for all four."""
    got = _four_stages(tmp_path)
    assert {COMPUTE_TYPES[p] for p in got.values()} == {auto_compute("cpu")}
