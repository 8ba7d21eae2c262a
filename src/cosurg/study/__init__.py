"""The user study: protocol, runner, recording, metrics, statistics, findings and report.

* :mod:`~cosurg.study.protocol`: the design (participants, tasks, modes, paths, seeds).
* :mod:`~cosurg.study.paths`: the LfD paths of a study and their cache.
* :mod:`~cosurg.study.runner`: :func:`run_study` (workers, resume, the folder lock).
* :mod:`~cosurg.study.store`: the SQLite study database; :mod:`~cosurg.study.export`.
* :mod:`~cosurg.study.metrics`, :mod:`~cosurg.study.outcome`: per-trial metrics.
* :mod:`~cosurg.study.stats`: Kruskal-Wallis + Dunn, Friedman + Wilcoxon.
* :mod:`~cosurg.study.findings`: the paper's findings as named specs (no matplotlib).
* :mod:`~cosurg.study.inputs`, :mod:`~cosurg.study.figures`, :mod:`~cosurg.study.report`,
  :mod:`~cosurg.study.html`: the report.
* :mod:`~cosurg.study.summary`: summary-only studies (per-trial metrics, no samples);
  :mod:`~cosurg.study.executor` (local | ray); :mod:`~cosurg.study.sweep_spec`,
  :mod:`~cosurg.study.sweep`, :mod:`~cosurg.study.sweep_output` and
  :mod:`~cosurg.study.power`: ``cosurg sweep`` and ``cosurg power``.

The names below are imported on first use (:func:`cosurg._exports.lazy`), so
``import cosurg.study`` and the spawned trial workers stay cheap (no scipy
statistics, no matplotlib).
"""

from __future__ import annotations

from cosurg._exports import lazy

_WHERE: dict[str, str] = {
    "LIKERT_STATEMENTS": "protocol",
    "LikertAnswer": "protocol",
    "StudyConfig": "protocol",
    "TrialPlan": "protocol",
    "design": "protocol",
    "trial_seed": "protocol",
    "IRLRun": "paths",
    "LearnedPath": "paths",
    "learn_path": "paths",
    "learn_paths": "paths",
    "StudyResult": "runner",
    "run_study": "runner",
    "StudyStore": "store",
    "FolderLock": "lock",
    "trial_outcome": "outcome",
    "UndefinedMetricError": "metrics",
    "completion_time": "metrics",
    "integrated_path_error": "metrics",
    "ldlj": "metrics",
    "sparc": "metrics",
    "MetricSummary": "stats",
    "analyse": "stats",
    "metric_summary": "stats",
    "FINDINGS": "findings",
    "Finding": "findings",
    "FindingSpec": "findings",
    "StudyNumbers": "findings",
    "evaluate_findings": "findings",
    "ReportInputs": "inputs",
    "Representative": "inputs",
    "build_report": "report",
    "StudyTask": "summary",
    "run_summary_study": "summary",
    "make_executor": "executor",
    "load_spec": "sweep_spec",
    "run_sweep": "sweep",
    "run_power": "power",
}

__all__ = sorted(_WHERE)

__getattr__, __dir__ = lazy(__name__, _WHERE, globals())
