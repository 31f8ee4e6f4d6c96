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
