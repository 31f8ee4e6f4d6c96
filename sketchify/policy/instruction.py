"""Offline instruction encoders for RT-1's language goals, over hashed word ids.

RT-1 embeds instructions with the Universal Sentence Encoder, which needs downloaded weights.
Here each lower-cased word is hashed (BLAKE2b, stable across processes and machines, unlike
Python's ``hash``) into one of ``buckets`` ids, and a learned encoder, trained with the policy,
turns the ids into the FiLM conditioning vector. Two encoders (``PolicyConfig.instruction_encoder``):

* ``"transformer"`` (the default): a small Transformer (one pre-norm layer, 4 heads) over the
  word vectors plus learned positions, read out at a leading summary token. It sees word order, so
  "move the apple near the can" and "move the can near the apple" get different vectors, and it
  binds words to their slot ("the blue can near the red block" is not "the red can near the
  blue block").
* ``"bag"``: the mean of the word vectors (an ``EmbeddingBag``), blind to word order: the encoder
  of checkpoints saved before ``instruction_encoder`` existed, kept so that they load and act as
  they did.
"""

from __future__ import annotations

import hashlib
import re

import numpy as np
import torch
from torch import nn

from sketchify.policy.config import INSTRUCTION_HEADS
from sketchify.policy.transformer import Block

PAD = 0  # id 0 is padding; words hash to 1 .. buckets-1
_WORD = re.compile(r"[a-z0-9]+")


def instruction_ids(text: str | None, buckets: int, words: int) -> np.ndarray:
    """int64 (words,) bucket ids of the first ``words`` words of ``text``, padded with PAD."""
    ids = np.full(words, PAD, np.int64)
    for i, word in enumerate(_WORD.findall((text or "").lower())[:words]):
        digest = hashlib.blake2b(word.encode(), digest_size=8).digest()
        ids[i] = 1 + int.from_bytes(digest, "little") % (buckets - 1)
    return ids


class InstructionEmbedding(nn.Module):
    """``(B, words) int64 ids -> (B, dim)``, the mean of the words' vectors (zero for no words).

    The ``"bag"`` encoder; its one weight is ``bag.weight``, as in the checkpoints it loads."""

    def __init__(self, buckets: int, dim: int, words: int) -> None:
        super().__init__()
        del words  # any number: a bag has no positions
        self.bag = nn.EmbeddingBag(buckets, dim, mode="mean", padding_idx=PAD)

    def forward(self, ids: torch.Tensor) -> torch.Tensor:
        return self.bag(ids)


class InstructionTransformer(nn.Module):
    """``(B, words) int64 ids -> (B, dim)``: a Transformer over the words, read at a summary token.

    The sequence is a summary token (the zero vector plus its own learned position, like BERT's
    [CLS]) followed by the words' vectors plus learned positions; padding is masked out as a key,
    so the output does not depend on it, and the columns after the batch's last word are cut
    (``instruction_ids`` pads at the end), which spares attention over 32 mostly empty slots.
    The summary token's final LayerNorm-ed vector is the output. One layer (attention, then a
    feed-forward MLP 2 x ``dim`` wide) learns which object "move the X near the Y" moves on
    unseen pairs as well as two did (tests/policy/test_instruction.py), for half the weights:
    at RT-1's ``dim`` 512 that is 2.1M parameters.
    """

    def __init__(self, buckets: int, dim: int, words: int, layers: int = 1,
                 heads: int = INSTRUCTION_HEADS, dropout: float = 0.0) -> None:
        super().__init__()
        self.embedding = nn.Embedding(buckets, dim, padding_idx=PAD)
        nn.init.normal_(self.embedding.weight, std=0.02)
        with torch.no_grad():
            self.embedding.weight[PAD].zero_()
        self.position = nn.Parameter(torch.zeros(1, words + 1, dim))  # [0]: the summary token
        nn.init.normal_(self.position, std=0.02)
        self.blocks = nn.ModuleList(Block(dim, heads, 2 * dim, dropout) for _ in range(layers))
        self.norm = nn.LayerNorm(dim)

    def forward(self, ids: torch.Tensor) -> torch.Tensor:
        b = ids.shape[0]
        keep = ids != PAD  # (B, W)
        columns = torch.arange(1, ids.shape[1] + 1, device=ids.device)
        n = int((keep * columns).max()) if ids.numel() else 0  # the last word's column + 1
        ids, keep = ids[:, :n], keep[:, :n]  # (B, n): the padding after every row's last word cut
        summary = torch.zeros(b, 1, self.embedding.embedding_dim, dtype=self.position.dtype, device=ids.device)
        x = torch.cat([summary, self.embedding(ids)], dim=1) + self.position[:, : n + 1]  # (B, 1 + n, E)
        keys = torch.cat([keep.new_ones(b, 1), keep], dim=1)  # (B, 1 + n): the summary token always
        mask = keys[:, None, None, :]  # (B, 1, 1, 1 + n), broadcast over heads and queries
        for block in self.blocks:
            x = block(x, mask)
        return self.norm(x[:, 0])  # (B, E)


# PolicyConfig.instruction_encoder -> encoder constructor ``(buckets, dim, words) -> module``.
INSTRUCTION_ENCODERS: dict[str, type[nn.Module]] = {
    "bag": InstructionEmbedding,
    "transformer": InstructionTransformer,
}
