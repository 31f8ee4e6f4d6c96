"""The main job: recordings -> hindsight sketch goals (T + A) -> WebDataset shards.

How the work is cut, and why the bytes do not depend on it (docs/design.md, "Relabel"):

* ``plan``: recordings are found, keyed by their path inside their input and packed in sorted
  order into shards, and each shard into parts of about ``batch_size`` episodes, from indexes
  only. The plan is a function of the inputs and the config, never of the engine or the
  worker count.
* ``worker``: a part is a pure function of its plan entry. A worker reads its recordings, makes
  every goal with A (every draw from (seed, episode key)) and T (loaded once per worker process,
  with ``threads`` torch threads: a config value like the seed), and writes the part's tar
  fragment (``shard_writer``) into OUT.
* ``engines``: the local process pool or Ray run the parts; the job joins each shard's parts in
  order, atomically, and rewrites the manifest after each shard (``outdir``: the journal that
  ``--resume`` trusts, with the inputs' fingerprints).
* ``samples`` builds a sample's members; ``augment`` is A; ``preview`` draws a contact sheet of
  an output.
"""

from sketchify.relabel.config import RelabelConfig, parse_mix, worker_count
from sketchify.relabel.errors import RelabelError
from sketchify.relabel.job import RelabelSummary, relabel
from sketchify.relabel.plan import (
    PartPlan,
    RecordingPlan,
    ShardPlan,
    episode_key,
    find_inputs,
    make_plan,
    plan_shards,
)

__all__ = [
    "PartPlan",
    "RecordingPlan",
    "RelabelConfig",
    "RelabelError",
    "RelabelSummary",
    "ShardPlan",
    "episode_key",
    "find_inputs",
    "make_plan",
    "parse_mix",
    "plan_shards",
    "relabel",
    "worker_count",
]
