"""Summary-only simulated studies: every trial's metrics, no per-tick samples.

A sweep or a power analysis runs thousands of whole studies; storing their per-tick
samples (about 44 MB a study) is pointless there. :func:`run_summary_study` runs one
study as :func:`cosurg.study.runner.run_study` does (the same design, participants,
trial seeds, shown path and :func:`~cosurg.study.outcome.trial_outcome`), keeps each
trial's outcome row, and decides the paper's findings on them exactly as the report
does (:func:`~cosurg.study.inputs.compute_stats`,
:meth:`~cosurg.study.inputs.ReportInputs.numbers`,
:func:`~cosurg.study.findings.evaluate_findings`). Its trial rows equal the full
recording's ``trials`` rows for the same configuration, trial by trial.

Speed: the trials run in the compiled trial loop (:mod:`cosurg.task._trial_kernel`, as
the full recording does), and each process keeps the task of every (configuration,
path, mode, disturbance) it has run (:func:`_task`), so a sweep's studies do not
rebuild them; every trial starts with the task's full reset.

The learned paths are an input (:class:`StudyTask.paths`): a sweep learns them once
per point (IRL cached by input hash, :func:`cosurg.study.paths.learn_paths`), as a lab
plans its paths once and then recruits participants, so the IRL findings are the
same in every study of a point.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any

import numpy as np

from cosurg.errors import ConfigError
from cosurg.study.findings import FINDINGS, FindingSpec, StudyNumbers, evaluate_findings
from cosurg.study.inputs import REPORT_METRICS, ReportInputs, compute_stats
from cosurg.study.outcome import trial_outcome
from cosurg.study.protocol import StudyConfig, TrialPlan, design
from cosurg.study.stats import MetricSummary

if TYPE_CHECKING:
    from cosurg.operators import ParticipantParams
    from cosurg.study.paths import LearnedPath
    from cosurg.task.config import TaskConfig
    from cosurg.task.trajectory_follow import TrajectoryFollowTask, TrialSpec

__all__ = [
    "ParticipantModel",
    "StudySummary",
    "StudyTask",
    "finding_effect",
    "participants_for",
    "run_summary_study",
    "run_summary_trial",
]


@dataclass(frozen=True)
class ParticipantModel:
    """How a study's simulated participants are drawn, beyond their number and seed.

    Attributes:
        noise_scale: factor on the operators' signal-dependent noise and tremor
            amplitude against the literature values (1: the default participants),
            >= 0 (:func:`cosurg.operators.sample_participants`).
    """

    noise_scale: float = 1.0

    def __post_init__(self) -> None:
        v = self.noise_scale
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
            raise ConfigError(f"participants.noise_scale: expected a finite value >= 0, got {v!r}")


def participants_for(config: StudyConfig, model: ParticipantModel) -> list[ParticipantParams]:
    """The study's participants P1..Pn: ``sample_participants(n, seed)`` as ``run_study``."""
    from cosurg.operators import sample_participants

    return sample_participants(
        config.participants, config.seed, noise_scale=float(model.noise_scale)
    )


@dataclass(frozen=True, eq=False)
class StudyTask:
    """One summary-only study to run (picklable: executors ship it to workers).

    Attributes:
        key: the study's name in a sweep (e.g. ``p0003-s0007``).
        config: the study's configuration (its ``seed`` draws participants and trials).
        paths: bundled path -> its learned path (every path of ``config.paths``).
        participants: how the participants are drawn.
        findings: the findings to decide (default: all of the paper's).
    """

    key: str
    config: StudyConfig
    paths: Mapping[int, LearnedPath]
    participants: ParticipantModel = field(default_factory=ParticipantModel)
    findings: tuple[FindingSpec, ...] = FINDINGS


@dataclass(frozen=True, eq=False)
class StudySummary:
    """What one summary-only study gives.

    Attributes:
        key: the task's key.
        seed: the study seed.
        trials: one row per trial in design order: the design columns (id,
            participant, task, mode, path, order, seed) and the outcome columns of
            :func:`~cosurg.study.outcome.trial_outcome`.
        metrics: per-study numbers, flat (see :func:`study_metrics`).
        verdicts: finding name -> ``reproduced`` | ``not reproduced`` | ``not testable``.
        effects: finding name -> its effect size (:func:`finding_effect`; NaN if none).
        wall_s: wall time of the study [s] (not a result: it differs run to run).
    """

    key: str
    seed: int
    trials: tuple[dict[str, Any], ...]
    metrics: dict[str, float]
    verdicts: dict[str, str]
    effects: dict[str, float]
    wall_s: float


def run_summary_trial(
    plan: TrialPlan,
    config: StudyConfig,
    path: LearnedPath,
    params: ParticipantParams,
) -> dict[str, Any]:
    """One trial, as ``run_study`` runs it, reduced to its design and outcome columns."""
    from cosurg.operators import SimulatedParticipant
    from cosurg.task.trajectory_follow import TrialSpec, run_trial_on

    task_config = config.task_config
    shown = task_config.shown_path(path.reference_mm, path.planned_mm)
    spec = TrialSpec(
        reference_mm=shown,
        planned_mm=path.planned_mm,
        mode=config.arbitration_mode(plan.mode),  # a label -> learned:FILE, as run_study
        disturbance=plan.disturbance,
        seed=plan.seed,
    )
    device = SimulatedParticipant(params)
    try:
        record = run_trial_on(_task(spec, task_config), spec, device)
    finally:
        device.close()
    row = {f.name: getattr(plan, f.name) for f in fields(plan)}  # asdict deep-copies: ~0.3 ms
    row.update(trial_outcome(record, shown, task_config, ldlj_lowpass_hz=config.ldlj_lowpass_hz))
    return row


_TASKS: OrderedDict[tuple[Any, ...], tuple[TrajectoryFollowTask, int]] = OrderedDict()
_MAX_TASK_BYTES = 256 * 2**20  # record buffers kept: a default task has ~1.6 MB (24 cells:
# 40 MB); a 1 ms, m = 100 task ~150 MB, so such a study keeps one at a time


def _task(spec: TrialSpec, task_config: TaskConfig) -> TrajectoryFollowTask:
    """A task for the spec's paths, mode and disturbance, built once per process.

    Tasks are kept by their inputs (the configuration and the paths' bytes), so the
    studies of a sweep point reuse them; every trial starts with a full reset.
    """
    from cosurg.task.trajectory_follow import TrajectoryFollowTask

    ref, plan = spec.reference_mm, spec.planned_mm
    key = (
        task_config,
        spec.mode,
        spec.disturbance,
        ref.shape,
        ref.tobytes(),
        plan.shape,
        plan.tobytes(),
    )
    hit = _TASKS.get(key)
    if hit is not None:
        _TASKS.move_to_end(key)
        return hit[0]
    task = TrajectoryFollowTask(
        ref, plan, spec.mode, spec.disturbance, task_config, outcome_only=True
    )
    size = sum(a.nbytes for a in vars(task).values() if isinstance(a, np.ndarray))
    while _TASKS and sum(n for _, n in _TASKS.values()) + size > _MAX_TASK_BYTES:
        _TASKS.popitem(last=False)[1][0].close()
    _TASKS[key] = (task, size)
    return task


def _cliff(ms: MetricSummary | None, better: str, other: str, lower: bool) -> float:
    """Cliff's delta of (better, other), signed so that > 0 is the paper's direction."""
    if ms is None:
        return math.nan
    for pr in ms.kruskal.pairwise:
        if (pr.a, pr.b) in ((better, other), (other, better)):
            d = pr.effect_size if pr.a == better else -pr.effect_size
            return -d if lower else d
    return math.nan


def finding_effect(spec: FindingSpec, numbers: StudyNumbers) -> float:
    """The effect size of one finding in one study (NaN where it has none).

    * comparisons of modes (``dunn``): Cliff's delta of the better mode against the
      other, signed so that > 0 points the paper's way (lower path error, higher
      LDLJ, ...); with several checks, the smallest (the verdict needs them all);
    * ``kruskal_not_significant``: epsilon² of the Kruskal-Wallis test;
    * ``within_sd``: (mean - paper mean) / paper SD of the hand-frame prediction error;
    * the IRL and smoothing findings: NaN (properties of the learned paths).
    """
    if spec.comparison == "dunn":
        ds = [
            _cliff(numbers.stats.get((t, spec.metric)), b, o, spec.lower) for t, b, o in spec.checks
        ]
        return float(min(ds)) if ds and not any(math.isnan(d) for d in ds) else math.nan
    if spec.comparison == "kruskal_not_significant":
        ms = numbers.stats.get((spec.checks[0][0], spec.metric))
        return math.nan if ms is None else float(ms.kruskal.effect_size)
    if spec.comparison == "within_sd":
        pe = numbers.prediction_error_hand_mm
        mean, sd = spec.paper_value
        return (float(np.mean(pe)) - mean) / sd if pe.size else math.nan
    return math.nan


def study_metrics(
    trials: Sequence[Mapping[str, Any]], stats: Sequence[MetricSummary]
) -> dict[str, float]:
    """Per-study numbers: success rate, mean prediction errors, and per (task, metric)
    the median of each mode and the Kruskal-Wallis p (``t1.path_error_mm_s.auto``,
    ``t1.path_error_mm_s.kw_p``)."""
    out: dict[str, float] = {
        "n_trials": float(len(trials)),
        "success_rate": float(np.mean([bool(r["success"]) for r in trials]))
        if trials
        else math.nan,
    }
    for key in ("prediction_error_mm", "prediction_error_hand_mm", "alpha_mean"):
        for task in sorted({int(r["task"]) for r in trials}):
            v = np.asarray([r[key] for r in trials if int(r["task"]) == task], np.float64)
            v = v[np.isfinite(v)]
            out[f"t{task}.{key}"] = float(np.mean(v)) if v.size else math.nan
    for ms in stats:
        if ms.metric not in REPORT_METRICS:
            continue
        for g in ms.groups:
            out[f"t{ms.task}.{ms.metric}.{g.mode}"] = g.median
        out[f"t{ms.task}.{ms.metric}.kw_p"] = float(ms.kruskal.p)
    return out


def run_summary_study(task: StudyTask) -> StudySummary:
    """Run one whole study summary-only and decide its findings.

    Returns:
        Its trial rows, per-study numbers, verdicts and effect sizes; everything but
        ``wall_s`` is a function of ``task`` alone.

    Raises:
        ConfigError: ``task.paths`` lacks a path of the study.
    """
    t0 = time.perf_counter()
    config = task.config
    missing = [p for p in config.paths if p not in task.paths]
    if missing:
        raise ConfigError(f"study {task.key}: no learned path for bundled paths {missing}")
    people = {p.name: p for p in participants_for(config, task.participants)}
    trials = tuple(
        run_summary_trial(plan, config, task.paths[plan.path], people[plan.participant])
        for plan in design(config)
    )
    stats = compute_stats(trials, config.mode_labels, within=False)  # the findings use KW + Dunn
    inputs = ReportInputs(
        study={"config": config.to_dict(), "seed": config.seed},
        trials=trials,
        paths={i: task.paths[i] for i in config.paths},
        representative=None,
        questionnaire=(),
        stats=stats,
        modes=config.mode_labels,
    )
    numbers = inputs.numbers()  # as the report decides them (the paper's three modes)
    found = evaluate_findings(numbers, task.findings)
    return StudySummary(
        key=task.key,
        seed=int(config.seed),
        trials=trials,
        metrics=study_metrics(trials, stats),
        verdicts={f.name: f.verdict for f in found},
        effects={s.name: finding_effect(s, numbers) for s in task.findings},
        wall_s=time.perf_counter() - t0,
    )
