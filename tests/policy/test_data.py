import itertools

import numpy as np
import pytest
import torch

from sketchify.policy.action_tokenizer import ActionTokenizer
from sketchify.policy.data import (
    ShardWindows,
    WindowConfig,
    action_statistics,
    collate,
    find_shards,
    make_window,
)
from sketchify.policy.errors import PolicyError
from sketchify.policy.instruction import instruction_ids
from sketchify.shards import read_shard

from .conftest import ACTION_NAMES, write_synthetic_shards


def _cfg(**kw):
    return WindowConfig(**{"goal": "sketch", "image_size": 32, "history": 6, "crop_scale": 0.95,
                           "shuffle_buffer": 16, **kw})


def _tokenizer(shards):
    actions, names = action_statistics(shards)
    return ActionTokenizer.fit(actions, names)


def test_statistics_cover_every_episode(shards_dir):
    shards = find_shards([shards_dir])
    actions, names = action_statistics(shards)
    assert names == tuple(ACTION_NAMES) and actions.shape == (4 * 8, 4)
    assert _tokenizer(shards).discrete == (False, False, False, True)


def test_window_pads_the_episode_start_with_the_first_frame(shards_dir):
    shards = find_shards([shards_dir])
    sample = next(read_shard(shards[0]))
    tok = _tokenizer(shards)
    rng = np.random.default_rng(0)
    early = make_window(sample, 2, tok, _cfg(random_crop=False), rng)
    assert early["frames"].shape == (6, 32, 32, 3) and early["frames"].dtype == np.uint8
    assert early["valid"].tolist() == [False, False, False, True, True, True]
    for i in range(4):  # steps -3..0 all show frame 0
        assert np.array_equal(early["frames"][i], early["frames"][3])
    assert not np.array_equal(early["frames"][3], early["frames"][5])
    assert early["tokens"][5].tolist() == tok.tokenize(sample.actions[2]).tolist()
    late = make_window(sample, 7, tok, _cfg(random_crop=False), rng)
    assert late["valid"].all() and np.array_equal(late["frames"][0], early["frames"][5])  # frame 2


def test_goal_per_modality(shards_dir):
    shards = find_shards([shards_dir])
    sample = next(read_shard(shards[0]))
    tok = _tokenizer(shards)
    rng = np.random.default_rng(0)
    sketch = make_window(sample, 0, tok, _cfg(random_crop=False), rng)["goal"]
    image = make_window(sample, 0, tok, _cfg(goal="image", random_crop=False), rng)["goal"]
    lang = make_window(sample, 0, tok, _cfg(goal="language"), rng)
    assert set(np.unique(sketch)) <= set(range(256)) and (sketch == sketch[..., :1]).all()  # grey lines
    assert not (image == image[..., :1]).all()  # the coloured block of the goal frame
    assert "goal" not in lang
    assert lang["instruction"].tolist() == instruction_ids(sample.meta["instruction"], 4096, 32).tolist()


def test_random_crop_moves_and_stays_aligned(shards_dir):
    shards = find_shards([shards_dir])
    sample = next(read_shard(shards[0]))
    tok = _tokenizer(shards)
    a = make_window(sample, 7, tok, _cfg(), np.random.default_rng(1))
    b = make_window(sample, 7, tok, _cfg(), np.random.default_rng(2))
    assert not np.array_equal(a["frames"], b["frames"])
    c = make_window(sample, 7, tok, _cfg(), np.random.default_rng(1))
    assert np.array_equal(a["frames"], c["frames"]) and np.array_equal(a["goal"], c["goal"])


def _keys_of(dataset, n):
    # Which (episode, step) each item is: the last valid frame and tokens identify it here.
    return [(it["tokens"][-1].tobytes(), it["frames"][-1].tobytes()) for it in itertools.islice(iter(dataset), n)]


@pytest.mark.parametrize(("episodes", "per_shard", "world"), [(4, 1, 2), (4, 4, 2), (6, 2, 3)])
def test_ranks_split_every_epoch_exactly(tmp_path, episodes, per_shard, world):
    shards = find_shards([write_synthetic_shards(tmp_path / "s", episodes, per_shard)])
    tok = _tokenizer(shards)
    cfg = _cfg(shuffle_buffer=1, random_crop=False)
    windows = episodes * 8
    seen = []
    for rank in range(world):
        seen += _keys_of(ShardWindows(shards, tok, cfg, rank, world), windows // world)
    everything = _keys_of(ShardWindows(shards, tok, cfg), windows)
    assert sorted(seen) == sorted(everything)
    assert len(set(everything)) == windows  # one epoch: every window exactly once


def test_dataloader_workers_split_and_skip_batches_resumes_the_stream(shards_dir):
    shards = find_shards([shards_dir])
    tok = _tokenizer(shards)
    cfg = _cfg()

    def batches(skip, workers, n):
        ds = ShardWindows(shards, tok, cfg, batch_size=4, skip_batches=skip)
        loader = torch.utils.data.DataLoader(ds, batch_size=4, collate_fn=collate, num_workers=workers)
        return [b["frames"] for b in itertools.islice(iter(loader), n)]

    for workers in (0, 2):
        full = batches(0, workers, 7)
        tail = batches(4, workers, 3)
        assert all(torch.equal(x, y) for x, y in zip(full[4:], tail, strict=True))
    two = batches(0, 2, 2)
    assert not torch.equal(two[0], two[1])


def test_missing_shards_are_one_line_errors(tmp_path):
    with pytest.raises(PolicyError, match="no such shard directory"):
        find_shards([tmp_path / "nope"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(Exception, match=r"manifest"):
        find_shards([tmp_path / "empty"])


def test_random_shift_moves_frames_and_goal_together(shards_dir):
    """DrQ's shift: the window moves as a whole (early fusion stays aligned), edges repeated."""
    from sketchify.policy.data import shifted

    image = np.arange(5 * 5 * 3, dtype=np.uint8).reshape(5, 5, 3)
    moved = shifted(image, (2, -1))  # right 2, up 1
    assert np.array_equal(moved[0:4, 2:], image[1:5, 0:3])  # content moved
    assert np.array_equal(moved[:, 0], moved[:, 1]) and np.array_equal(moved[4], moved[3])  # edges repeated
    shards = find_shards([shards_dir])
    sample = next(read_shard(shards[0]))
    tok = _tokenizer(shards)
    plain = make_window(sample, 7, tok, _cfg(random_crop=False, crop_scale=1.0), np.random.default_rng(2))
    shift = make_window(sample, 7, tok, _cfg(random_crop=False, crop_scale=1.0, shift_px=3), np.random.default_rng(2))
    rng = np.random.default_rng(2)
    dx, dy = (int(v) for v in rng.integers(-3, 4, size=2))
    assert (dx, dy) != (0, 0)
    assert np.array_equal(shift["goal"], shifted(plain["goal"], (dx, dy)))
    assert all(np.array_equal(s, shifted(p, (dx, dy))) for s, p in zip(shift["frames"], plain["frames"], strict=True))
    # Without a shift the stream of draws is what it was before shifts existed.
    again = make_window(sample, 7, tok, _cfg(random_crop=False, crop_scale=1.0), np.random.default_rng(2))
    assert np.array_equal(again["frames"], plain["frames"])
