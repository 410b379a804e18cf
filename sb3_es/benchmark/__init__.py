"""Reproduce the paper's results tables and curves with rl-zoo3: ``python -m sb3_es.benchmark run|report``.

- :mod:`~sb3_es.benchmark.paper`: the paper's tables;
- :mod:`~sb3_es.benchmark.runs`: planning, running and scheduling the (algo, env, seed) runs;
- :mod:`~sb3_es.benchmark.records`: the committed per-run results;
- :mod:`~sb3_es.benchmark.checkpoints`: the committed state of runs stopped before their budget;
- :mod:`~sb3_es.benchmark.report`: tables, README and curves;
- :mod:`~sb3_es.benchmark.cli`: the command line.
"""

from sb3_es.benchmark.cli import main
from sb3_es.benchmark.paper import PAPER, PAPER_LABELS, paper_value
from sb3_es.benchmark.report import SUMMARY_FIELDS, plot_curves, summarize
from sb3_es.benchmark.runs import ALGORITHMS, plan

__all__ = ["ALGORITHMS", "PAPER", "PAPER_LABELS", "SUMMARY_FIELDS", "main", "paper_value", "plan", "plot_curves", "summarize"]
