"""The thesis's studies, rerunnable with one command (``kinbi experiment NAME --preset P``).

``sanity`` (section 9.1), ``sample_efficiency`` (9.2) and ``invariance`` (9.3), each at the
presets ``ci``, ``cpu`` and ``thesis`` (:mod:`kinbi.experiments.presets`). A study is a
:class:`~kinbi.experiments.plan.Plan` of collect, train and evaluate steps, run through a
step cache keyed by each step's inputs (:mod:`kinbi.experiments.cache`), summarised into a
JSON of success rates next to the thesis's (:mod:`kinbi.experiments.thesis_results`) and
drawn like figures 9.1-9.3 (:mod:`kinbi.experiments.figures`).
"""

from kinbi.experiments.presets import PRESETS
from kinbi.experiments.runner import run_study
from kinbi.experiments.studies import STUDIES, get_study

__all__ = ["PRESETS", "STUDIES", "get_study", "run_study"]
