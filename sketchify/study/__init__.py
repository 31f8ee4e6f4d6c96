"""``sketchify study``: the paper's study on one machine (paper sec. IV, issue 29).

Demonstrations recorded and relabelled once; RT-Sketch, RT-1-Goal-Image and RT-1 trained with one
recipe (``recipe.RECIPE``) that differs only in ``--goal``; H1-H4 evaluated on held-out scenarios;
``report.md``, ``study.json`` (schema ``sketchify/schemas/study.schema.json``), plots and strips
with paired comparisons on the same scenarios. ``run_study(StudyConfig(out=...))`` from Python;
see docs/study.md.
"""

from sketchify.study.config import SIZES, StudyConfig
from sketchify.study.errors import StudyError

__all__ = ["SIZES", "StudyConfig", "StudyError"]
