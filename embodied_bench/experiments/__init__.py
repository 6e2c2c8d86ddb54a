"""Experiments: a YAML in ``configs/experiments/`` (:mod:`.spec`), run with caching (:mod:`.runner`), every number
written to ``docs/results/<name>.json`` and ``docs/results.md`` regenerated from them (:mod:`.report`).
``tools/run_experiments.py NAME`` does all three."""
from .report import load_results, summarize, write_report
from ..provenance import git_commit
from .runner import ExperimentRunner, run_experiment
from .spec import ExperimentSpec, load_experiment

__all__ = ["ExperimentRunner", "ExperimentSpec", "git_commit", "load_experiment", "load_results", "run_experiment",
           "summarize", "write_report"]
