"""``sketchify eval``: closed-loop evaluation of policies in the PyBullet tabletop (paper sec. IV).

``evaluate(EvalConfig(...), out)`` runs the suites' episodes in worker processes and writes
``metrics.json`` (schema ``sketchify/schemas/eval-metrics.schema.json``), ``report.md``, bar plots
and one rollout strip per episode. See docs/eval.md.
"""

from sketchify.eval.config import EvalConfig
from sketchify.eval.errors import EvalError

__all__ = ["EvalConfig", "EvalError"]
