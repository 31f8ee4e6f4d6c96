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
* ``samples`` builds a sample's members; ``sketchify.goals.augment`` is A; ``preview`` draws a contact sheet of
  an output.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sketchify.relabel.config import RelabelConfig
    from sketchify.relabel.job import RelabelSummary

# Imported on first use (PEP 562), so that ``relabel`` can start the workers' forkserver before
# the readers, numpy and OpenCV are imported here (engines/forkserver.py).
_EXPORTS = {
    "PartPlan": "sketchify.relabel.plan",
    "RecordingPlan": "sketchify.relabel.plan",
    "RelabelConfig": "sketchify.relabel.config",
    "RelabelError": "sketchify.relabel.errors",
    "RelabelSummary": "sketchify.relabel.job",
    "ShardPlan": "sketchify.relabel.plan",
    "episode_key": "sketchify.relabel.plan",
    "find_inputs": "sketchify.relabel.plan",
    "make_plan": "sketchify.relabel.plan",
    "parse_mix": "sketchify.relabel.config",
    "plan_shards": "sketchify.relabel.plan",
    "worker_count": "sketchify.relabel.config",
}

__all__ = sorted([*_EXPORTS, "relabel"])


def relabel(config: RelabelConfig) -> RelabelSummary:
    """Run the whole job (``job.relabel``), the workers' forkserver started first."""
    from sketchify.relabel.engines import forkserver

    started = forkserver.prestart(config)
    from sketchify.relabel.job import relabel as run

    try:
        return run(config)
    except BaseException:
        if started:
            forkserver.stop()  # it may still be importing torch
        raise


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'sketchify.relabel' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
