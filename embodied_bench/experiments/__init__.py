"""Experiments: a YAML in ``configs/experiments/`` (:mod:`.spec`), run with caching (:mod:`.runner`), every number
written to ``docs/results/<name>.json`` and ``docs/results.md`` regenerated from them (:mod:`.report`), as are the
README's marked results tables (:mod:`.readme_tables`).
``tools/run_experiments.py NAME`` does all three."""
from ..provenance import git_commit
from .readme_tables import update_readme_tables
from .report import load_results, summarize, write_report
from .runner import ExperimentRunner, run_experiment
from .spec import ExperimentSpec, load_experiment

__all__ = ["ExperimentRunner", "ExperimentSpec", "git_commit", "load_experiment", "load_results", "run_experiment",
           "summarize", "update_readme_tables", "write_report"]
