import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sketchify.policy.action_tokenizer import ActionTokenizer
from sketchify.policy.errors import PolicyError


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 12), st.floats(1e-3, 1e3))
def test_round_trip_within_half_a_bin(seed, dims, spread):
    rng = np.random.default_rng(seed)
    actions = (rng.normal(size=(50, dims)) * spread).astype(np.float32)
    tok = ActionTokenizer.fit(actions)
    tokens = tok.tokenize(actions)
    assert tokens.dtype == np.int64 and tokens.min() >= 0 and tokens.max() <= 255
    err = np.abs(tok.detokenize(tokens) - actions)
    assert (err <= tok.bin_width() / 2 * (1 + 1e-4) + 1e-6).all()
    # The extremes land in the first and last bins: the whole range is used.
    assert (tokens.min(0) == 0).all() and (tokens.max(0) == 255).all()


def test_out_of_range_is_clipped_and_mode_is_a_class():
    # mode: 0 = continue, 1 = terminate (docs/actions.md); any small integer class works.
    actions = np.array([[0.0, 0, 0], [1.0, 1, 5], [0.5, 0, 2]], np.float32)
    tok = ActionTokenizer.fit(actions, ["x", "mode", "terminate"])
    assert tok.discrete == (False, True, True)
    tokens = tok.tokenize(np.array([[-3.0, 1, 5], [9.0, 0, 0]]))
    assert tokens.tolist() == [[0, 1, 5], [255, 0, 0]]
    assert tok.detokenize(tokens)[:, 1:].tolist() == [[1.0, 5.0], [0.0, 0.0]]  # classes exactly


def test_constant_dim_and_dict_round_trip():
    actions = np.array([[0.25, 1.0], [0.25, 3.0]], np.float32)
    tok = ActionTokenizer.fit(actions, ["gripper", "y"])
    assert abs(tok.detokenize(tok.tokenize(actions))[0, 0] - 0.25) <= tok.bin_width()[0] / 2
    assert ActionTokenizer.from_dict(tok.to_dict()) == tok


@pytest.mark.parametrize("bad", [[[0.5], [1.0]], [[-1.0], [2.0]], [[0.0], [300.0]]])
def test_discrete_dim_needs_small_integers(bad):
    with pytest.raises(PolicyError, match="discrete dim 'mode'"):
        ActionTokenizer.fit(np.array(bad), ["mode"])


def test_rejects_nan_and_name_mismatch():
    with pytest.raises(PolicyError, match="NaN"):
        ActionTokenizer.fit(np.array([[np.nan]]))
    with pytest.raises(PolicyError, match="2 action names for 1 dims"):
        ActionTokenizer.fit(np.zeros((3, 1)), ["a", "b"])


def test_mean_readout_moves_by_less_than_a_bin_and_ignores_a_far_mode():
    tok = ActionTokenizer((0.0, 0.0), (256.0, 2.0), (False, True), ("x", "mode"), bins=256)  # 1.0 per bin
    probs = np.zeros((2, 256))
    probs[0, 100], probs[0, 101] = 0.6, 0.4  # between two neighbouring bins
    probs[1, 1] = 1.0
    assert tok.decode(probs, "mode")[0] == 100.5  # the most likely bin's centre
    x, mode = tok.decode(probs, "mean")
    assert abs(x - (0.6 * 100.5 + 0.4 * 101.5)) < 1e-4 and mode == 1.0  # a class keeps its mode
    probs[0, 200] = 0.3  # a second mode far away is not averaged in
    assert abs(tok.decode(probs / probs.sum(-1, keepdims=True), "mean")[0] - x) < 1e-4
    with pytest.raises(PolicyError, match="readout"):
        tok.decode(probs, "median")


def test_eval_knows_the_policys_readouts_and_default_decay():
    """eval names them without importing torch; they must stay the policy's."""
    from sketchify.eval import config
    from sketchify.policy.action_tokenizer import READOUTS
    from sketchify.policy.inference import ENSEMBLE_DECAY

    assert config.READOUTS == READOUTS and config.ENSEMBLE_DECAY == ENSEMBLE_DECAY
