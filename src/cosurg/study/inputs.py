"""What the study report shows: :class:`ReportInputs` and :class:`Representative`.

:meth:`ReportInputs.from_store` builds them from a finished study's database and its
learned paths; :meth:`ReportInputs.numbers` gives what the findings are decided on.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cosurg.errors import DataError
from cosurg.study.findings import StudyNumbers
from cosurg.study.protocol import LikertAnswer
from cosurg.study.stats import DEFAULT_MODES, MetricSummary, metric_summary

if TYPE_CHECKING:
    from cosurg.study.paths import LearnedPath
    from cosurg.study.protocol import StudyConfig
    from cosurg.study.store import StudyStore
    from cosurg.study.sweep_output import SweepResult

__all__ = ["REPORT_METRICS", "ReportInputs", "Representative", "compute_stats", "report_modes"]

FloatArray = NDArray[np.float64]

REPORT_METRICS: tuple[str, ...] = (
    "path_error_mm_s",
    "path_error_mm2",
    "completion_time_s",
    "ldlj",
    "sparc",
)
"""Trial metrics whose statistics the report computes when none are given."""


@dataclass(frozen=True, eq=False)
class Representative:
    """The trial of Fig. 7: one auto trial with disturbance.

    Attributes:
        participant: participant id.
        task: 1 or 2.
        mode: ``auto``.
        path: bundled path index (the paper's "trial").
        trial_id: the trial's id in the database.
        disturbance_t_s: when the step disturbance starts [s], or None.
        t: (T,) tick times [s].
        alpha: (T,) dominance factor.
        rule: (T,) int rule set (0 conservative, 1 moderate, 2 aggressive).
        measured: (T, 3) measured tool positions [mm].
        hand: (T, 3) mapped hand positions [mm].
        reference_mm: (M, 3) the path shown to the operator [mm] (``task_config.reference``).
        planned_mm: (K, 3) the planned path [mm].
    """

    participant: str
    task: int
    mode: str
    path: int
    trial_id: int
    disturbance_t_s: float | None
    t: FloatArray
    alpha: FloatArray
    rule: NDArray[np.integer[Any]]
    measured: FloatArray
    hand: FloatArray
    reference_mm: FloatArray
    planned_mm: FloatArray

    @classmethod
    def from_store(cls, store: StudyStore, config: StudyConfig) -> Representative | None:
        """Median-skill participant, auto mode, the disturbance task, first path; or None."""
        people = [p["id"] for p in store.participants()]
        if not people:
            return None
        pid = people[(len(people) - 1) // 2]  # P3 of P1..P5, as the simulated study
        task = 2 if 2 in config.tasks else config.tasks[0]
        rows = [
            r
            for r in store.trials(status="done")
            if r["participant"] == pid and r["task"] == task and r["mode"] == "auto"
        ]
        if not rows:
            return None
        row = min(rows, key=lambda r: config.paths.index(r["path"]))
        rec = store.samples(row["id"])
        path = store.paths()[row["path"]]
        return cls(
            participant=pid,
            task=task,
            mode="auto",
            path=int(row["path"]),
            trial_id=int(row["id"]),
            disturbance_t_s=config.task_config.disturbance_t_s,
            t=rec["t"],
            alpha=rec["alpha"],
            rule=rec["rule"],
            measured=rec["measured"],
            hand=rec["hand"],
            reference_mm=config.task_config.shown_path(path["reference_mm"], path["planned_mm"]),
            planned_mm=path["planned_mm"],
        )


@dataclass(frozen=True, eq=False)
class ReportInputs:
    """Everything the report shows.

    Attributes:
        study: ``config`` (mapping), ``seed``, ``version``, ``n_participants``,
            ``wall_time_s``, ``n_trials``; optional ``simulated`` (default True). Other
            keys are shown as they are.
        trials: one mapping per trial with participant, task (1 no disturbance, 2
            step disturbance), mode, path (bundled path 1..4), order, success,
            completion_time_s (NaN/None: never reached the target), path_error_mm_s,
            path_error_mm2, ldlj, sparc, prediction_error_mm, prediction_error_hand_mm, alpha_mean,
            alpha_share_above_half, rule_switches.
        paths: path index -> its :class:`~cosurg.study.paths.LearnedPath` (IRL runs,
            planned path, curvature radii).
        representative: the trial of Fig. 7, or None (the section says so).
        questionnaire: :class:`LikertAnswer` (or mappings of its fields) of real
            participants; empty for simulated ones.
        stats: :class:`~cosurg.study.stats.MetricSummary` per (task, metric); when
            empty, computed from ``trials`` for :data:`REPORT_METRICS`.
        modes: the labels of the modes compared, in table order; when empty, the
            paper's three followed by any other mode of ``trials`` in order of first
            appearance (:func:`report_modes`).
        sweep: a finished sweep (:func:`~cosurg.study.sweep_output.load_sweep`) for the
            section "What it takes to reproduce the paper", or None.
    """

    study: Mapping[str, Any]
    trials: Sequence[Mapping[str, Any]]
    paths: Mapping[int, LearnedPath]
    representative: Representative | None
    questionnaire: Sequence[LikertAnswer | Mapping[str, Any]]
    stats: tuple[MetricSummary, ...] = ()
    modes: tuple[str, ...] = ()
    sweep: SweepResult | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "modes", tuple(self.modes) or report_modes(self.trials))

    @classmethod
    def from_store(
        cls,
        store: StudyStore,
        config: StudyConfig,
        paths: Mapping[int, LearnedPath],
        wall_s: float,
        sweep: SweepResult | None = None,
    ) -> ReportInputs:
        """The report inputs of a study: its done trials, statistics and paths.

        Args:
            store: the open study database.
            config: the study's configuration.
            paths: the learned paths of the study (:func:`cosurg.study.paths.learn_paths`).
            wall_s: wall time of the run [s].
            sweep: a finished sweep for the section on reproducing the paper.
        """
        trials = store.trials(status="done")
        modes = config.mode_labels
        study = store.study()
        people = store.participants()
        kinds = {p["kind"] for p in people}
        return cls(
            study={
                "config": study["config"],
                "seed": study["seed"],
                "version": study["package_version"],
                "n_participants": len(people),
                "n_trials": len(trials),
                "wall_time_s": wall_s,
                "simulated": kinds <= {"simulated"},
                "created_utc": study["created_utc"],
                "database": str(store.path),
            },
            trials=trials,
            paths=dict(paths),
            representative=Representative.from_store(store, config),
            questionnaire=store.answers(),
            stats=compute_stats(trials, modes),
            modes=modes,
            sweep=sweep,
        )

    def numbers(self, stats: Sequence[MetricSummary] | None = None) -> StudyNumbers:
        """The numbers the paper's findings are decided on (default stats: :attr:`stats`,
        or computed from the trials if that is empty).

        The paper's findings compare the paper's three modes, so they are decided
        within those three (the paper's family of tests): when this study has other
        modes, the statistics are recomputed over the paper's modes alone, and adding
        a mode changes no verdict. The added modes are compared in
        :func:`~cosurg.study.findings.mode_comparisons`, over all modes.
        """
        if self.modes != DEFAULT_MODES:
            stats = compute_stats(self.trials, DEFAULT_MODES)
        elif stats is None:
            stats = self.stats or compute_stats(self.trials, self.modes)
        h = self.task_setting("shared", "horizon")
        return StudyNumbers.from_study(
            self.paths, self.trials, stats, horizon=None if h is None else int(h)
        )

    def task_setting(self, *keys: str) -> Any:
        """A setting of the study's task configuration by its path (None if not recorded).

        ``task_setting("shared", "horizon")`` is ``study["config"]["task_config"]
        ["shared"]["horizon"]``.
        """
        v: Any = self.study.get("config", {})
        for k in ("task_config", *keys):
            if not isinstance(v, Mapping) or k not in v:
                return None
            v = v[k]
        return v


# ------------------------------------------------------------------ statistics
def report_modes(trials: Sequence[Mapping[str, Any]]) -> tuple[str, ...]:
    """The paper's three modes, then every other mode of ``trials`` in order of appearance."""
    extra = dict.fromkeys(str(r.get("mode")) for r in trials if r.get("mode") is not None)
    return DEFAULT_MODES + tuple(m for m in extra if m not in DEFAULT_MODES)


def compute_stats(
    trials: Sequence[Mapping[str, Any]],
    modes: Sequence[str] = DEFAULT_MODES,
    *,
    within: bool = True,
) -> tuple[MetricSummary, ...]:
    """:func:`~cosurg.study.stats.metric_summary` over ``modes`` per task and metric with
    enough data (``within``: with the Friedman tests)."""
    tasks = list(dict.fromkeys(str(r.get("task")) for r in trials))
    out = []
    for task in tasks:
        for metric in REPORT_METRICS:
            if not any(metric in r for r in trials):
                continue
            try:
                out.append(metric_summary(trials, task, metric, tuple(modes), within=within))
            except DataError:
                continue  # fewer than two modes with data: the tables say "no data"
    return tuple(out)
