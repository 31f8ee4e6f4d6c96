"""Instruction encoders (issue 29): the transformer keeps word order and learns which object an
instruction moves; the bag of words cannot, and old bag-of-words checkpoints load and act as before.

The learning test: "move the X near the Y" over the simulator's catalogue names (one to three
words: "apple", "blue can", "yellow chip bag"), the encoder plus a linear head over the objects
trained to name X, and tested on held-out (X, Y) pairs in both orders. The pick is the candidate
(X or Y) with the higher logit, ties to the earlier catalogue entry, so an encoder that gives
(X, Y) and (Y, X) the same vector picks the same object in both and scores exactly 0.5.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
import torch
from torch import nn

from sketchify.policy import Policy, PolicyConfig, PolicyNetwork, resolve_config
from sketchify.policy.action_tokenizer import ActionTokenizer
from sketchify.policy.checkpoint import load_policy_checkpoint, save_policy
from sketchify.policy.errors import PolicyError
from sketchify.policy.instruction import (
    INSTRUCTION_ENCODERS,
    InstructionEmbedding,
    InstructionTransformer,
    instruction_ids,
)
from sketchify.sim.catalogue import CATALOGUE

BUCKETS, DIM, WORDS = 1024, 64, 32  # the tiny and sim presets' instruction sizes
NAMES = [item.name for item in CATALOGUE]


def _ids(*texts: str, words: int = WORDS) -> torch.Tensor:
    return torch.from_numpy(np.stack([instruction_ids(t, BUCKETS, words) for t in texts]))  # (B, words)


def test_ids_are_stable():
    """The hashing is the one every shard and checkpoint so far used (BLAKE2b, not ``hash``)."""
    assert instruction_ids("Move the apple near the blue can", 1024, 8).tolist() == [
        206, 139, 499, 189, 139, 356, 854, 0,
    ]


def test_word_order_changes_the_transformer_encoding_not_the_bag():
    torch.manual_seed(0)
    forward, backward = "move the apple near the blue can", "move the blue can near the apple"
    encoder = InstructionTransformer(BUCKETS, DIM, WORDS).eval()
    a, b = encoder(_ids(forward, backward))
    assert (a - b).abs().max() > 1e-2 * a.abs().max()  # freshly initialised, already apart
    ids = _ids(forward)
    permuted = ids.clone()
    permuted[0, :7] = ids[0, torch.randperm(7, generator=torch.Generator().manual_seed(1))]
    assert not torch.equal(permuted, ids)
    assert not torch.allclose(encoder(permuted), encoder(ids), atol=1e-4)
    swapped = _ids("move the blue can near the red block", "move the red can near the blue block")
    a, b = encoder(swapped)  # the same words, the colours bound to the other objects
    assert (a - b).abs().max() > 1e-2 * a.abs().max()
    bag = InstructionEmbedding(BUCKETS, DIM, WORDS)
    a, b = bag(_ids(forward, backward))
    assert torch.allclose(a, b) and torch.allclose(bag(permuted), bag(ids))
    assert torch.allclose(*bag(swapped))


def test_transformer_ignores_padding():
    """The same instruction alone, beside a longer one, and with a shorter padding budget."""
    torch.manual_seed(0)
    encoder = InstructionTransformer(BUCKETS, DIM, WORDS).eval()
    alone = encoder(_ids("open the top drawer"))
    beside = encoder(_ids("open the top drawer", "pick the green can from the top drawer and place it"))
    assert torch.allclose(alone[0], beside[0], atol=1e-6)
    empty = encoder(_ids("", "open the top drawer"))
    assert torch.isfinite(empty).all() and not torch.allclose(empty[0], empty[1])


def _pairs_split(held_out: int = 24) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    """Unordered object pairs: ``held_out`` for testing, the rest for training (both orders each)."""
    pairs = list(itertools.combinations(range(len(NAMES)), 2))
    np.random.default_rng(0).shuffle(pairs)
    return pairs[held_out:], pairs[:held_out]


def _move_near(pairs: list[tuple[int, int]]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """ids (N, WORDS), target (N,), reference (N,) of "move the X near the Y", both orders."""
    ordered = [*pairs, *((y, x) for x, y in pairs)]
    ids = _ids(*(f"move the {NAMES[x]} near the {NAMES[y]}" for x, y in ordered))
    return ids, torch.tensor([x for x, _ in ordered]), torch.tensor([y for _, y in ordered])


def _which_object_accuracy(encoder: str, steps: int = 150) -> float:
    """Held-out accuracy of encoder + linear head at naming the object to move (about 4 s)."""
    torch.manual_seed(0)
    train_pairs, test_pairs = _pairs_split()
    ids, target, _ = _move_near(train_pairs)
    model = nn.Sequential(INSTRUCTION_ENCODERS[encoder](BUCKETS, DIM, WORDS), nn.Linear(DIM, len(NAMES)))
    optimizer = torch.optim.AdamW(model.parameters(), lr=3e-3)
    for _ in range(steps):
        batch = torch.randint(len(ids), (32,))
        loss = nn.functional.cross_entropy(model(ids[batch]), target[batch])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    ids, target, reference = _move_near(test_pairs)
    with torch.no_grad():
        logits = model.eval()(ids)  # (N, objects)
    first, second = torch.minimum(target, reference), torch.maximum(target, reference)
    score = lambda i: logits.gather(1, i[:, None])[:, 0]  # noqa: E731
    pick = torch.where(score(first) >= score(second), first, second)
    return float((pick == target).float().mean())


def test_transformer_learns_which_object_to_move_on_unseen_pairs():
    assert _which_object_accuracy("transformer") >= 0.9


def test_bag_of_words_cannot_tell_which_object_to_move():
    assert _which_object_accuracy("bag") == 0.5  # the same vector for (X, Y) and (Y, X)


def test_instruction_encoder_config():
    assert resolve_config("sim", goal="language").instruction_encoder == "transformer"
    cfg = resolve_config("tiny", goal="language", action_dim=4)
    assert PolicyConfig.from_dict(cfg.to_dict()) == cfg
    old = {k: v for k, v in cfg.to_dict().items() if k != "instruction_encoder"}
    assert PolicyConfig.from_dict(old).instruction_encoder == "bag"  # saved before the field
    with pytest.raises(PolicyError, match="instruction_encoder = 'lstm'"):
        PolicyConfig(instruction_encoder="lstm")
    with pytest.raises(PolicyError, match="instruction_dim = 30"):
        PolicyConfig(goal="language", instruction_dim=30)
    assert PolicyConfig(goal="language", instruction_dim=30, instruction_encoder="bag").instruction_dim == 30


def test_bag_of_words_checkpoint_loads_and_acts_as_before(tmp_path, monkeypatch):
    """A checkpoint as saved before ``instruction_encoder`` existed (no such key, one
    ``instruction.bag.weight``) loads as a bag-of-words policy that acts as the saved network."""
    torch.manual_seed(0)
    cfg = resolve_config("tiny", goal="language", image_size=32, history=2, action_dim=2,
                         instruction_encoder="bag")
    network = PolicyNetwork(cfg)
    torch.nn.init.normal_(network.efficientnet.films[0].proj.weight)  # make the instruction matter
    tokenizer = ActionTokenizer.fit(np.random.default_rng(0).normal(size=(50, 2)), ["x", "y"], bins=256)
    path = tmp_path / "policy.safetensors"
    old_dict = lambda self: {k: v for k, v in dataclasses.asdict(self).items() if k != "instruction_encoder"}  # noqa: E731
    with monkeypatch.context() as m:
        m.setattr(PolicyConfig, "to_dict", old_dict)
        save_policy(path, network, cfg, tokenizer, {}, step=1)
    ckpt = load_policy_checkpoint(path)
    assert ckpt.policy_config == cfg and [k for k in ckpt.state_dict if k.startswith("instruction.")] == [
        "instruction.bag.weight"
    ]
    loaded = Policy.load(path)
    assert isinstance(loaded.network.instruction, InstructionEmbedding)
    ids = _ids("move the apple near the blue can", words=cfg.instruction_words)
    weight = ckpt.state_dict["instruction.bag.weight"]
    assert torch.equal(loaded.network.instruction(ids), nn.functional.embedding_bag(ids, weight, mode="mean",
                                                                                    padding_idx=0))
    saved = Policy(network, tokenizer)
    frames = np.random.default_rng(1).integers(0, 256, (3, 32, 32, 3), dtype=np.uint8)
    for text in ("move the apple near the blue can", "open the top drawer"):
        saved.reset(text)
        loaded.reset(text)
        for frame in frames:
            assert np.array_equal(saved.act(frame), loaded.act(frame))
