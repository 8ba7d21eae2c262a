"""The paper's findings, decided from a study's numbers (Sec. V).

Each finding is a named :class:`FindingSpec` in :data:`FINDINGS`: the paper's claim,
its value, the comparison that decides it and the threshold that comparison uses.
:func:`evaluate_findings` applies them to a :class:`StudyNumbers`, the handful of
numbers of a study that the findings need (per-path IRL summaries and curvature
radii, task-1 prediction errors, the mode statistics). That is all: no figures, no
matplotlib, no files, so a sweep or a power analysis can decide the findings of
thousands of simulated studies.

A finding whose data are missing is "not testable"; the comparisons of modes use
Kruskal-Wallis with Dunn's multiple comparisons (Bonferroni), as the paper does.

A study that adds modes to the paper's three (``learned:FILE``, ...) compares each
added mode with the paper's modes in :func:`mode_comparisons`: per task and metric,
Dunn's test over all the study's modes, and whether the added mode is better, worse
or not significantly different.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

from cosurg.errors import DataError
from cosurg.study.stats import MetricSummary, PairwiseResult

if TYPE_CHECKING:
    from cosurg.study.paths import LearnedPath

__all__ = [
    "CURVATURE_VARIANTS",
    "FINDINGS",
    "SIGNIFICANCE",
    "Comparison",
    "Finding",
    "FindingSpec",
    "ModeComparison",
    "StudyNumbers",
    "Verdict",
    "as_float",
    "evaluate_findings",
    "fmt_num",
    "fmt_p",
    "mean_sd",
    "mode_comparisons",
    "trial_values",
]

FloatArray = NDArray[np.float64]
Verdict = Literal["reproduced", "not reproduced", "not testable"]
Comparison = Literal[
    "converges_within", "at_least", "descending", "within_sd", "dunn", "kruskal_not_significant"
]
IRLKey = tuple[str, str, str]
"""(estimator, algo, quantity), e.g. ("sampled", "deep", "convergence_episode")."""


@dataclass(frozen=True)
class Finding:
    """One row of "the paper's findings against this run"."""

    finding: str
    paper: str
    this_run: str
    criterion: str
    verdict: Verdict
    name: str = ""


@dataclass(frozen=True)
class FindingSpec:
    """One of the paper's findings and how a run decides it.

    Attributes:
        name: stable key (a sweep's column).
        finding: the paper's claim.
        paper: the paper's value as the report prints it.
        paper_value: the same, as numbers.
        comparison: how this run's numbers are compared (see :data:`_EVALUATORS`).
        threshold: the numbers the comparison uses (e.g. the paper's rates, the
            significance level).
        criterion: how the report states the criterion; ``{t0}``, ``{t1}``, ... are
            the thresholds and ``{p0}``, ... the paper's values.
        metric: the trial metric of a comparison of modes.
        checks: (task, better mode, other mode) of a comparison of modes.
        lower: whether "better" means a lower median.
    """

    name: str
    finding: str
    paper: str
    paper_value: tuple[float, ...]
    comparison: Comparison
    threshold: tuple[float, ...]
    criterion: str
    metric: str = ""
    checks: tuple[tuple[str, str, str], ...] = ()
    lower: bool = True

    def criterion_text(self) -> str:
        values = {f"t{i}": v for i, v in enumerate(self.threshold)}
        values.update({f"p{i}": v for i, v in enumerate(self.paper_value)})
        return self.criterion.format(**values)


SIGNIFICANCE = 0.05
"""Significance level of every test of the findings (and of the bars of Fig. 8)."""
_ALPHA = (SIGNIFICANCE,)

FINDINGS: tuple[FindingSpec, ...] = (
    FindingSpec(
        name="irl_convergence",
        finding="Deep IRL converges faster than linear IRL, within 1000 episodes",
        paper="deep within 1000 episodes, linear about 5000",
        paper_value=(1000.0, 5000.0),
        comparison="converges_within",
        threshold=(1000.0,),
        criterion="mean convergence episode (sampled estimator): deep <= {t0:g} and deep < "
        "linear; the paper's {p1:g} for linear is shown, not tested",
    ),
    FindingSpec(
        name="irl_success_rate",
        finding="Both IRL policies reach the target from most start states",
        paper="deep 68.9%, linear 73.9%",
        paper_value=(0.689, 0.739),
        comparison="at_least",
        threshold=(0.689, 0.739),
        criterion="at least as high as the paper's: deep >= {t0:.1%} and linear >= {t1:.1%} "
        "(sampled estimator, mean over paths)",
    ),
    FindingSpec(
        name="smoothing_curvature",
        finding="Convolution + cubic spline gives the largest minimum curvature radius, "
        "then cubic spline, then linear interpolation",
        paper="1.01 / 0.33 / 0.02 (unit not stated)",
        paper_value=(1.01, 0.33, 0.02),
        comparison="descending",
        threshold=(),
        criterion="same ordering conv+cubic > cubic > linear; the values are not comparable, "
        "since the paper does not state its unit",
    ),
    FindingSpec(
        name="lms_prediction_error",
        finding="The LMS predicts the operator's input to within about a millimetre",
        paper="0.86 ± 0.35 mm",
        paper_value=(0.86, 0.35),
        comparison="within_sd",
        threshold=(1.0,),
        criterion="this run's mean within the paper's mean ± {t0:g} SD, [{lo:.3g}, {hi:.3g}] mm",
        metric="prediction_error_hand_mm",
    ),
    FindingSpec(
        name="path_error_auto_vs_none",
        finding="Auto has less path error than none in both tasks",
        paper="p = 1e-7 (task 1), 2e-7 (task 2)",
        paper_value=(1e-7, 2e-7),
        comparison="dunn",
        threshold=_ALPHA,
        criterion="in each case Dunn (Bonferroni) p < {t0:g} and the median of auto lower than "
        "that of none",
        metric="path_error_mm_s",
        checks=(("1", "auto", "none"), ("2", "auto", "none")),
    ),
    FindingSpec(
        name="path_error_auto_vs_simple",
        finding="Auto has less path error than simple without disturbance",
        paper="p = 0.0349 (task 1)",
        paper_value=(0.0349,),
        comparison="dunn",
        threshold=_ALPHA,
        criterion="in each case Dunn (Bonferroni) p < {t0:g} and the median of auto lower than "
        "that of simple",
        metric="path_error_mm_s",
        checks=(("1", "auto", "simple"),),
    ),
    FindingSpec(
        name="completion_time_simple_vs_auto",
        finding="Simple is faster than auto in both tasks",
        paper="p = 0.0373 (task 1), 0.0186 (task 2)",
        paper_value=(0.0373, 0.0186),
        comparison="dunn",
        threshold=_ALPHA,
        criterion="in each case Dunn (Bonferroni) p < {t0:g} and the median completion time of "
        "simple lower than that of auto",
        metric="completion_time_s",
        checks=(("1", "simple", "auto"), ("2", "simple", "auto")),
    ),
    FindingSpec(
        name="ldlj_auto_under_disturbance",
        finding="Auto is smoother than none and simple under disturbance",
        paper="p = 0.0058 (vs none), 0.0349 (vs simple), task 2",
        paper_value=(0.0058, 0.0349),
        comparison="dunn",
        threshold=_ALPHA,
        criterion="in each case Dunn (Bonferroni) p < {t0:g} and the median LDLJ of auto "
        "higher (closer to 0) than the other's",
        metric="ldlj",
        checks=(("2", "auto", "none"), ("2", "auto", "simple")),
        lower=False,
    ),
    FindingSpec(
        name="ldlj_no_effect_without_disturbance",
        finding="The mode has no effect on smoothness without disturbance",
        paper="no significant effect (task 1)",
        paper_value=(),
        comparison="kruskal_not_significant",
        threshold=_ALPHA,
        criterion="Kruskal-Wallis p >= {t0:g} for LDLJ in task 1 (as in the paper, no "
        "significant effect; not an equivalence test)",
        metric="ldlj",
        checks=(("1", "", ""),),
    ),
)
"""The paper's findings, in the order of its Sec. V."""


# ------------------------------------------------------------------ numbers
def as_float(v: object) -> float:
    """``v`` as a float; None is NaN.

    Raises:
        DataError: ``v`` is not a number.
    """
    if v is None:
        return math.nan
    try:
        return float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise DataError(f"expected a number, got {v!r}") from None


def trial_values(trials: Iterable[Mapping[str, Any]], key: str, **where: object) -> FloatArray:
    """Finite values of ``key`` in the trials matching ``where`` (compared as strings)."""
    out = [
        as_float(r.get(key))
        for r in trials
        if all(str(r.get(k)) == str(v) for k, v in where.items())
    ]
    a = np.asarray(out, dtype=np.float64)
    return a[np.isfinite(a)]


def mean_sd(a: FloatArray) -> tuple[float, float]:
    """Mean and sample SD (NaN where undefined)."""
    if a.size == 0:
        return math.nan, math.nan
    return float(np.mean(a)), float(np.std(a, ddof=1)) if a.size > 1 else math.nan


def fmt_num(x: object) -> str:
    """A number as the report prints it (3 significant digits, "n/a" for NaN)."""
    v = as_float(x)
    if math.isnan(v):
        return "n/a"
    if math.isinf(v):
        return "∞" if v > 0 else "−∞"
    if abs(v) >= 1e6:
        return f"{v:.3g}"
    if v == round(v) or abs(v) >= 1000:
        return f"{v:.0f}"
    return f"{v:.3g}"


def fmt_p(p: float) -> str:
    """A p value as the report prints it."""
    if math.isnan(p):
        return "n/a"
    return f"{p:.1e}" if p < 0.001 else f"{p:.4f}"


def _n_paths(n: int) -> str:
    return "1 path" if n == 1 else f"{n} paths"


CURVATURE_VARIANTS: tuple[str, ...] = ("conv_cubic", "cubic", "linear")


@dataclass(frozen=True, eq=False)
class StudyNumbers:
    """The numbers of one study that the findings are decided on.

    Attributes:
        irl: (estimator, algo, quantity) -> (n_paths,) values, in path order, NaN
            left out; quantity ``convergence_episode`` or ``success_rate``.
        curvature_mm: ``conv_cubic``, ``cubic``, ``linear`` -> (n_paths,) minimum
            curvature radii [mm].
        prediction_error_hand_mm: (n,) LMS prediction errors of the task-1 trials in
            the hand frame, before motion scaling [mm] (the paper's 0.86 mm is of the
            "human inputs to the interface").
        stats: (task, metric) -> the mode statistics of that task and metric.
        horizon: m, the prediction horizon the errors average over (k = 1..m), or
            None if not known.
    """

    irl: Mapping[IRLKey, FloatArray]
    curvature_mm: Mapping[str, FloatArray]
    prediction_error_hand_mm: FloatArray
    stats: Mapping[tuple[str, str], MetricSummary]
    horizon: int | None = None

    @classmethod
    def from_study(
        cls,
        paths: Mapping[int, LearnedPath],
        trials: Sequence[Mapping[str, Any]],
        stats: Iterable[MetricSummary],
        horizon: int | None = None,
    ) -> StudyNumbers:
        """The numbers of a study's learned paths, trial rows and statistics."""
        order = sorted(paths)
        irl: dict[IRLKey, FloatArray] = {}
        for est in ("exact", "sampled"):
            for algo in ("deep", "linear"):
                for q in ("convergence_episode", "success_rate"):
                    a = np.asarray(
                        [
                            as_float(getattr(paths[p].runs(est)[algo].summary, q))
                            for p in order
                            if algo in paths[p].runs(est)
                        ],
                        dtype=np.float64,
                    )
                    irl[est, algo, q] = a[~np.isnan(a)]
        curvature = {
            k: np.asarray([getattr(paths[p].curvature, f"{k}_mm") for p in order], np.float64)
            for k in CURVATURE_VARIANTS
        }
        return cls(
            irl=irl,
            curvature_mm=curvature,
            prediction_error_hand_mm=trial_values(trials, "prediction_error_hand_mm", task=1),
            stats={(str(s.task), s.metric): s for s in stats},
            horizon=horizon,
        )


# ------------------------------------------------------------------ evaluators
Outcome = tuple[Verdict, str]


def _irl(n: StudyNumbers, est: str, algo: str, q: str) -> FloatArray:
    return n.irl.get((est, algo, q), np.zeros(0))


def _converges_within(spec: FindingSpec, n: StudyNumbers) -> Outcome:
    deep = _irl(n, "sampled", "deep", "convergence_episode")
    lin = _irl(n, "sampled", "linear", "convergence_episode")
    if not (deep.size and lin.size):
        return "not testable", "no sampled-estimator IRL summaries"
    d, li = float(np.mean(deep)), float(np.mean(lin))
    verdict: Verdict = "reproduced" if d <= spec.threshold[0] and d < li else "not reproduced"
    text = (
        f"mean over {_n_paths(deep.size)}: deep {fmt_num(d)}, linear {fmt_num(li)} episodes "
        f"(per path: deep {', '.join(fmt_num(x) for x in deep)}; "
        f"linear {', '.join(fmt_num(x) for x in lin)})"
    )
    return verdict, text


def _at_least(spec: FindingSpec, n: StudyNumbers) -> Outcome:
    deep = _irl(n, "sampled", "deep", "success_rate")
    lin = _irl(n, "sampled", "linear", "success_rate")
    if not (deep.size and lin.size):
        return "not testable", "no sampled-estimator IRL summaries"
    d, li = float(np.mean(deep)), float(np.mean(lin))
    ok = d >= spec.threshold[0] and li >= spec.threshold[1]
    text = f"deep {100 * d:.1f}%, linear {100 * li:.1f}% (mean over {_n_paths(deep.size)})"
    ex_d = _irl(n, "exact", "deep", "success_rate")
    ex_l = _irl(n, "exact", "linear", "success_rate")
    if ex_d.size and ex_l.size:
        text += (
            f"; exact estimator: deep {100 * float(np.mean(ex_d)):.1f}%, "
            f"linear {100 * float(np.mean(ex_l)):.1f}%"
        )
    return ("reproduced" if ok else "not reproduced"), text


def _descending(spec: FindingSpec, n: StudyNumbers) -> Outcome:
    curv = {k: n.curvature_mm.get(k, np.zeros(0)) for k in CURVATURE_VARIANTS}
    if not all(v.size for v in curv.values()):
        return "not testable", "no curvature radii"
    m = [float(np.mean(curv[k])) for k in CURVATURE_VARIANTS]
    ok = all(a > b for a, b in zip(m[:-1], m[1:], strict=True))
    text = " / ".join(fmt_num(x) for x in m) + f" mm (mean over {_n_paths(curv['linear'].size)})"
    return ("reproduced" if ok else "not reproduced"), text


def _sd_band(spec: FindingSpec) -> tuple[float, float]:
    mean, sd = spec.paper_value
    k = spec.threshold[0]
    return mean - k * sd, mean + k * sd


def _within_sd(spec: FindingSpec, n: StudyNumbers) -> Outcome:
    pe = n.prediction_error_hand_mm
    if not pe.size:
        return "not testable", "no prediction errors in task 1"
    lo, hi = _sd_band(spec)
    mean_pe, sd = mean_sd(pe)
    verdict: Verdict = "reproduced" if lo <= mean_pe <= hi else "not reproduced"
    k = "k = 1..m" if n.horizon is None else f"k = 1..{n.horizon}"
    text = (
        f"{fmt_num(mean_pe)} ± {fmt_num(sd)} mm in the hand frame, before motion scaling "
        f"(mean ± SD over {pe.size} task-1 trials; each trial's mean over the "
        f"predictions {k} ticks ahead)"
    )
    if mean_pe < lo:
        text += "; below the paper's range, i.e. a more accurate prediction than the paper's"
    return verdict, text


def _pair(pairs: Sequence[PairwiseResult], a: str, b: str) -> PairwiseResult | None:
    for pr in pairs:
        if {pr.a, pr.b} == {a, b}:
            return pr
    return None


def _median(ms: MetricSummary, mode: str) -> float:
    for g in ms.groups:
        if g.mode == mode:
            return g.median
    return math.nan


def _compare(
    spec: FindingSpec, n: StudyNumbers, task: str, better: str, other: str
) -> tuple[bool | None, str]:
    """Is ``better`` significantly (Dunn) lower/higher than ``other`` in ``task``?"""
    ms = n.stats.get((task, spec.metric))
    label = f"task {task}"
    if ms is None:
        return None, f"{label}: no data"
    pr = _pair(ms.kruskal.pairwise, better, other)
    mb, mo = _median(ms, better), _median(ms, other)
    if pr is None or math.isnan(pr.p_adjusted) or math.isnan(mb) or math.isnan(mo):
        return None, f"{label}: no {better}/{other} comparison"
    ok = pr.p_adjusted < spec.threshold[0] and (mb < mo if spec.lower else mb > mo)
    text = (
        f"{label}: median {better} {fmt_num(mb)} vs {other} {fmt_num(mo)}, "
        f"Dunn p = {fmt_p(pr.p_adjusted)} {pr.stars}"
    )
    return ok, text


def _dunn(spec: FindingSpec, n: StudyNumbers) -> Outcome:
    results = [_compare(spec, n, task, b, o) for task, b, o in spec.checks]
    oks = [r for r, _ in results]
    verdict: Verdict
    if any(r is False for r in oks):
        verdict = "not reproduced"
    elif any(r is None for r in oks) or not oks:
        verdict = "not testable"
    else:
        verdict = "reproduced"
    return verdict, "; ".join(t for _, t in results)


def _kruskal_not_significant(spec: FindingSpec, n: StudyNumbers) -> Outcome:
    task = spec.checks[0][0]
    ms = n.stats.get((task, spec.metric))
    if ms is None or math.isnan(ms.kruskal.p):
        return "not testable", f"task {task}: no LDLJ statistics"
    verdict: Verdict = "reproduced" if ms.kruskal.p >= spec.threshold[0] else "not reproduced"
    text = (
        f"task {task}: Kruskal-Wallis H = {fmt_num(ms.kruskal.statistic)}, "
        f"p = {fmt_p(ms.kruskal.p)} {ms.kruskal.stars}"
    )
    return verdict, text


_EVALUATORS: dict[str, Callable[[FindingSpec, StudyNumbers], Outcome]] = {
    "converges_within": _converges_within,
    "at_least": _at_least,
    "descending": _descending,
    "within_sd": _within_sd,
    "dunn": _dunn,
    "kruskal_not_significant": _kruskal_not_significant,
}


def _criterion(spec: FindingSpec) -> str:
    if spec.comparison == "within_sd":
        lo, hi = _sd_band(spec)
        values = {f"t{i}": v for i, v in enumerate(spec.threshold)}
        return spec.criterion.format(lo=lo, hi=hi, **values)
    return spec.criterion_text()


def evaluate_findings(
    numbers: StudyNumbers, specs: Sequence[FindingSpec] = FINDINGS
) -> tuple[Finding, ...]:
    """Decide each finding from a study's numbers.

    Args:
        numbers: the study's numbers (:meth:`StudyNumbers.from_study`).
        specs: the findings to decide (default: the paper's, :data:`FINDINGS`).

    Returns:
        One :class:`Finding` per spec, in order.
    """
    out = []
    for spec in specs:
        verdict, text = _EVALUATORS[spec.comparison](spec, numbers)
        out.append(Finding(spec.finding, spec.paper, text, _criterion(spec), verdict, spec.name))
    return tuple(out)


# ------------------------------------------------------------------ added modes
HIGHER_IS_BETTER: frozenset[str] = frozenset({"ldlj", "sparc"})
"""Metrics where a higher median is better (smoothness, closer to 0); lower elsewhere."""


@dataclass(frozen=True)
class ModeComparison:
    """An added mode against one other mode, in one task and metric (Dunn, all modes).

    ``verdict`` is ``better``/``worse`` (Dunn p < :data:`SIGNIFICANCE`, by the medians
    and the metric's direction), ``no significant difference``, or ``not testable``.
    """

    task: str
    metric: str
    mode: str
    other: str
    median: float
    other_median: float
    p_adjusted: float
    stars: str
    verdict: str


def mode_comparisons(
    stats: Iterable[MetricSummary], mode: str, others: Sequence[str], metrics: Sequence[str]
) -> tuple[ModeComparison, ...]:
    """``mode`` against each of ``others`` per task (in the stats' order) and metric.

    Args:
        stats: summaries over all of the study's modes (the Dunn p values are those of
            the study's family of comparisons, Bonferroni over all its pairs).
        mode: the added mode's label.
        others: the modes to compare it with (e.g. the paper's three).
        metrics: the metrics, in order.
    """
    index = {(str(s.task), s.metric): s for s in stats}
    tasks = list(dict.fromkeys(str(s.task) for s in index.values()))
    out = []
    for task in tasks:
        for metric in metrics:
            ms = index.get((task, metric))
            for other in others:
                if ms is None:
                    out.append(
                        ModeComparison(task, metric, mode, other, math.nan, math.nan, math.nan,
                                       "n/a", "not testable")
                    )  # fmt: skip
                    continue
                pr = _pair(ms.kruskal.pairwise, mode, other)
                m, mo = _median(ms, mode), _median(ms, other)
                if pr is None or math.isnan(pr.p_adjusted) or math.isnan(m) or math.isnan(mo):
                    verdict, p, st = "not testable", math.nan, "n/a"
                else:
                    p, st = pr.p_adjusted, pr.stars
                    if not p < SIGNIFICANCE or m == mo:
                        verdict = "no significant difference"
                    elif (m > mo) == (metric in HIGHER_IS_BETTER):
                        verdict = "better"
                    else:
                        verdict = "worse"
                out.append(ModeComparison(task, metric, mode, other, m, mo, p, st, verdict))
    return tuple(out)
