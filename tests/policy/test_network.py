import pytest
import torch

from sketchify.cli import main
from sketchify.policy.config import PRESETS, PolicyConfig, efficientnet, resolve_config
from sketchify.policy.efficientnet import EfficientNet, FiLM, block_specs
from sketchify.policy.errors import PolicyError
from sketchify.policy.network import PolicyNetwork, count_parameters

# (variant, MBConv blocks, head channels, trunk parameters) of the standard EfficientNets
# (Tan & Le 2019; the trunk is the published total less the 1000-way classifier).
VARIANTS = [("b0", 16, 1280, 4.0e6), ("b1", 23, 1280, 6.5e6), ("b2", 23, 1408, 7.7e6), ("b3", 26, 1536, 10.7e6)]


@pytest.mark.parametrize(("variant", "blocks", "head", "params"), VARIANTS)
def test_efficientnet_variants(variant, blocks, head, params):
    mult = efficientnet(variant)
    with torch.device("meta"):
        net = EfficientNet(mult["width_mult"], mult["depth_mult"], in_channels=3)
    assert len(block_specs(**mult)) == blocks
    assert net.out_channels == head
    assert abs(count_parameters(net) - params) / params < 0.05


def test_efficientnet_strides_by_32_and_takes_six_channels():
    net = EfficientNet(0.25, 0.5, in_channels=6)
    out = net(torch.randn(2, 6, 64, 96))
    assert out.shape == (2, net.out_channels, 2, 3)


@pytest.mark.parametrize("stride, side", [(32, 2), (16, 4), (8, 8)])
def test_output_stride_keeps_a_larger_map_with_the_same_weights(stride, side):
    net = EfficientNet(0.25, 0.5, in_channels=6, output_stride=stride)
    assert net(torch.randn(1, 6, 64, 64)).shape[2:] == (side, side)
    # Only strides change, so the parameters are the paper network's, and a policy config
    # without the key (an older checkpoint) loads as stride 32.
    assert count_parameters(net) == count_parameters(EfficientNet(0.25, 0.5, in_channels=6))
    assert PolicyConfig.from_dict({"goal": "sketch"}).output_stride == 32
    with pytest.raises(PolicyError, match="output_stride = 12"):
        PolicyConfig(output_stride=12)


def test_film_starts_as_identity_and_conditions():
    film = FiLM(5, 4)
    x, cond = torch.randn(2, 4, 3, 3), torch.randn(2, 5)
    assert torch.equal(film(x, cond), x)
    torch.nn.init.normal_(film.proj.weight)
    y = film(x, cond)
    assert not torch.allclose(y[0], x[0]) and not torch.allclose(y[0] / x[0], y[1] / x[1])


@pytest.mark.parametrize("goal", ["sketch", "image", "language"])
def test_forward_shapes_per_goal_modality(goal):
    cfg = resolve_config("tiny", goal=goal, image_size=32, action_dim=5)
    net = PolicyNetwork(cfg)
    assert net.efficientnet.stem[0].in_channels == (3 if goal == "language" else 6)
    frames = torch.randint(0, 256, (2, 6, 32, 32, 3), dtype=torch.uint8)
    goal_img = torch.randint(0, 256, (2, 32, 32, 3), dtype=torch.uint8)
    ids = torch.randint(0, cfg.instruction_buckets, (2, cfg.instruction_words))
    logits = net(frames, goal_img if goal != "language" else None, ids if goal == "language" else None)
    assert logits.shape == (2, 6, 5, 256)


def test_config_errors_quote_the_value():
    with pytest.raises(PolicyError, match="goal = 'audio'"):
        PolicyConfig(goal="audio")
    with pytest.raises(PolicyError, match="unknown preset 'huge'"):
        resolve_config("huge")
    with pytest.raises(PolicyError, match="action_dim = 0"):
        PolicyNetwork(PRESETS["tiny"])


def test_rt1_dry_run_parameter_count(capsys):
    assert main(["train-policy", "--preset", "rt1", "--dry-run"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1].startswith("parameters: ")
    n = int(lines[-1].split(": ")[1])
    assert 28_000_000 <= n <= 42_000_000
    assert any("EfficientNet width 1.2 depth 1.4: 26 MBConv" in line for line in lines)
    assert main(["train-policy", "--preset", "rt1", "--goal", "language", "--dry-run"]) == 0
    n_lang = int(capsys.readouterr().out.strip().splitlines()[-1].split(": ")[1])
    assert n < n_lang <= 42_000_000  # FiLM layers and the instruction embedding on top
