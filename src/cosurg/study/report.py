"""The study report: one self-contained ``report.html`` beside the paper (Sec. V, Fig. 2, 6-8).

:func:`build_report` turns a :class:`ReportInputs` (what the runner collected) into
an HTML file that opens offline: CSS inline, figures embedded as base64 PNG data
URIs, no scripts, fonts or links outside the file. It contains the study header,
the IRL learning curves and summary (Fig. 6), the planned paths (Fig. 2), the
representative auto trial (Fig. 7), the box plots of the three metrics (Fig. 8),
the statistics tables, the LMS prediction error and alpha statistics, the table
"the paper's findings against this run" (:func:`evaluate_findings`) and the
questionnaire.

Nothing is invented: every number comes from the inputs, every finding is decided
from this run's numbers by the criterion printed beside it, and a finding whose
data are missing is "not testable". Questionnaire answers exist only for real
participants (:class:`LikertAnswer`); for simulated ones the report says so.

Figures are bare ``matplotlib.figure.Figure`` objects rendered by the Agg canvas
(no pyplot state); matplotlib is imported only when a report is built.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

from cosurg.errors import DataError
from cosurg.study.protocol import LIKERT_STATEMENTS, LikertAnswer
from cosurg.study.stats import DEFAULT_MODES, MetricSummary, PairwiseResult, summarise

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "FIG8_METRICS",
    "LIKERT_STATEMENTS",
    "REPORT_METRICS",
    "SECTIONS",
    "Finding",
    "LikertAnswer",
    "ReportInputs",
    "build_report",
    "evaluate_findings",
]

FloatArray = NDArray[np.float64]
Verdict = Literal["reproduced", "not reproduced", "not testable"]

REPORT_METRICS: tuple[str, ...] = (
    "path_error_mm_s",
    "path_error_mm2",
    "completion_time_s",
    "ldlj",
    "sparc",
)
"""Trial metrics whose statistics the report computes when none are given."""

FIG8_METRICS: tuple[str, ...] = ("path_error_mm_s", "completion_time_s", "ldlj")
"""The three metrics of Fig. 8, in panel order."""

_LABELS: dict[str, str] = {
    "path_error_mm_s": "integrated path error [mm·s]",
    "path_error_mm2": "integrated path error, arc-length form [mm²]",
    "completion_time_s": "completion time [s]",
    "ldlj": "LDLJ (closer to 0 = smoother)",
    "sparc": "SPARC (closer to 0 = smoother)",
}
_TASKS: dict[str, str] = {"1": "Task 1 (no disturbance)", "2": "Task 2 (step disturbance)"}
_MODE_COLOURS: dict[str, str] = {"none": "#9e9e9e", "simple": "#4c72b0", "auto": "#dd8452"}
_RULES: tuple[tuple[str, str], ...] = (
    ("conservative", "#4daf4a"),
    ("moderate", "#ffb000"),
    ("aggressive", "#e41a1c"),
)
_ALGORITHMS: dict[str, str] = {"deep": "MaxEnt Deep IRL", "linear": "MaxEnt IRL"}

SECTIONS: tuple[tuple[str, str], ...] = (
    ("study", "Study"),
    ("learning", "IRL learning curves (Fig. 6) and summary"),
    ("paths", "Raw, smoothed and realigned paths (Fig. 2)"),
    (
        "representative",
        "Mode switching and dominance factor of a representative participant (Fig. 7)",
    ),
    ("metrics", "Metrics by mode and task (Fig. 8)"),
    ("statistics", "Statistics"),
    ("prediction", "LMS prediction error and dominance factor"),
    ("findings", "The paper's findings against this run"),
    ("questionnaire", "Questionnaire"),
)
"""(anchor, heading) of every section, in order."""


# ------------------------------------------------------------------ data model


@dataclass(frozen=True, eq=False)
class ReportInputs:
    """Everything the report shows; the runner fills it.

    Attributes:
        study: ``config`` (mapping), ``seed``, ``version``, ``n_participants``,
            ``wall_time_s``, ``n_trials``; optional ``simulated`` (default True). Other
            keys are shown as they are.
        trials: one mapping per trial with participant, task (1 no disturbance, 2
            step disturbance), mode, trial (path index 1..4), order, success,
            completion_time_s (NaN/None: never reached the target), path_error_mm_s,
            path_error_mm2, ldlj, sparc, prediction_error_mm, alpha_mean,
            alpha_share_above_half, rule_switches.
        irl: path index -> {"exact": {"deep": s, "linear": s}, "sampled": {...},
            "histories": {"deep": (n, 4), "linear": (n, 4)}}, s = dict(success_rate,
            reached_target, demo_match, convergence_episode, wall_s, estimator);
            histories (episode, return, grad_norm, elapsed_s) of the sampled estimator.
        planning: path index -> {"raw_mm": (K, 3), "smooth_mm": (L, 3),
            "reference_mm": (M, 3), "curvature_mm": {"linear", "cubic", "conv_cubic"}}.
        representative: participant, optional trial / disturbance_t_s, and one auto
            trial with disturbance: t (T,) s, alpha (T,), rule (T,) int (0 conservative,
            1 moderate, 2 aggressive), measured (T, 3), reference (M, 3), planned (K, 3)
            [mm]. Empty: the section says so.
        questionnaire: :class:`LikertAnswer` (or mappings of its fields) of real
            participants; empty for simulated ones.
        stats: :class:`~cosurg.study.stats.MetricSummary` per (task, metric); when
            empty, computed from ``trials`` for :data:`REPORT_METRICS`.
    """

    study: dict[str, Any]
    trials: list[dict[str, Any]]
    irl: dict[Any, Any]
    planning: dict[Any, Any]
    representative: dict[str, Any]
    questionnaire: list[Any]
    stats: tuple[MetricSummary, ...] = ()


@dataclass(frozen=True)
class Finding:
    """One row of "the paper's findings against this run"."""

    finding: str
    paper: str
    this_run: str
    criterion: str
    verdict: Verdict


# ------------------------------------------------------------------ numbers


def _float(v: object) -> float:
    if v is None:
        return math.nan
    try:
        return float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise DataError(f"expected a number, got {v!r}") from None


def _values(trials: Iterable[Mapping[str, Any]], key: str, **where: object) -> FloatArray:
    """Finite values of ``key`` in the trials matching ``where`` (compared as strings)."""
    out = [
        _float(r.get(key)) for r in trials if all(str(r.get(k)) == str(v) for k, v in where.items())
    ]
    a = np.asarray(out, dtype=np.float64)
    return a[np.isfinite(a)]


def _mean_sd(a: FloatArray) -> tuple[float, float]:
    if a.size == 0:
        return math.nan, math.nan
    return float(np.mean(a)), float(np.std(a, ddof=1)) if a.size > 1 else math.nan


def _num(x: object) -> str:
    v = _float(x)
    if math.isnan(v):
        return "n/a"
    if math.isinf(v):
        return "∞" if v > 0 else "−∞"
    if abs(v) >= 1e6:
        return f"{v:.3g}"
    if v == round(v) or abs(v) >= 1000:
        return f"{v:.0f}"
    return f"{v:.3g}"


def _p(p: float) -> str:
    if math.isnan(p):
        return "n/a"
    return f"{p:.1e}" if p < 0.001 else f"{p:.4f}"


def _pm(a: FloatArray, unit: str = "") -> str:
    m, sd = _mean_sd(a)
    if math.isnan(m):
        return "n/a"
    return f"{_num(m)} ± {_num(sd)}{unit} (n = {a.size})"


def _n_paths(n: int) -> str:
    return "1 path" if n == 1 else f"{n} paths"


def _sorted_keys(d: Mapping[Any, Any]) -> list[Any]:
    return sorted(d, key=lambda k: (0, int(k), "") if str(k).isdigit() else (1, 0, str(k)))


# ------------------------------------------------------------------ statistics


def _compute_stats(trials: Sequence[Mapping[str, Any]]) -> tuple[MetricSummary, ...]:
    """:func:`~cosurg.study.stats.summarise` per task and metric that has enough data."""
    tasks = list(dict.fromkeys(str(r.get("task")) for r in trials))
    out = []
    for task in tasks:
        for metric in REPORT_METRICS:
            if not any(metric in r for r in trials):
                continue
            try:
                out.append(summarise(trials, task, metric, DEFAULT_MODES))
            except DataError:
                continue  # fewer than two modes with data: the tables say "no data"
    return tuple(out)


def _index(stats: Iterable[MetricSummary]) -> dict[tuple[str, str], MetricSummary]:
    return {(str(s.task), s.metric): s for s in stats}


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


# ------------------------------------------------------------------ findings


def _compare(
    st: Mapping[tuple[str, str], MetricSummary],
    task: str,
    metric: str,
    better: str,
    other: str,
    lower: bool,
) -> tuple[bool | None, str]:
    """Is ``better`` significantly (Dunn p < 0.05) lower/higher than ``other``?"""
    ms = st.get((task, metric))
    label = f"task {task}"
    if ms is None:
        return None, f"{label}: no data"
    pr = _pair(ms.kruskal.pairwise, better, other)
    mb, mo = _median(ms, better), _median(ms, other)
    if pr is None or math.isnan(pr.p_adjusted) or math.isnan(mb) or math.isnan(mo):
        return None, f"{label}: no {better}/{other} comparison"
    ok = pr.p_adjusted < 0.05 and (mb < mo if lower else mb > mo)
    text = (
        f"{label}: median {better} {_num(mb)} vs {other} {_num(mo)}, "
        f"Dunn p = {_p(pr.p_adjusted)} {pr.stars}"
    )
    return ok, text


def _combine(results: Sequence[bool | None]) -> Verdict:
    if any(r is False for r in results):
        return "not reproduced"
    if any(r is None for r in results) or not results:
        return "not testable"
    return "reproduced"


def _irl_values(irl: Mapping[Any, Any], estimator: str, algorithm: str, key: str) -> FloatArray:
    out = []
    for p in _sorted_keys(irl):
        s = (irl[p] or {}).get(estimator, {}).get(algorithm)
        if s is not None and key in s:
            out.append(_float(s[key]))
    a = np.asarray(out, dtype=np.float64)
    return a[~np.isnan(a)]


def evaluate_findings(
    inputs: ReportInputs, stats: Sequence[MetricSummary] | None = None
) -> tuple[Finding, ...]:
    """Decide each of the paper's findings from this run's numbers.

    Args:
        inputs: the report inputs.
        stats: the statistics to use; default ``inputs.stats``, or computed from the
            trials if that is empty.

    Returns:
        One :class:`Finding` per finding of the paper, in the order of its Sec. V.
    """
    if stats is None:
        stats = inputs.stats or _compute_stats(inputs.trials)
    st = _index(stats)
    rows: list[Finding] = []

    # IRL convergence (Fig. 6), from the sampled estimator, as in the paper's Algorithm 1.
    deep = _irl_values(inputs.irl, "sampled", "deep", "convergence_episode")
    lin = _irl_values(inputs.irl, "sampled", "linear", "convergence_episode")
    if deep.size and lin.size:
        d, li = float(np.mean(deep)), float(np.mean(lin))
        verdict: Verdict = "reproduced" if d <= 1000 and d < li else "not reproduced"
        text = (
            f"mean over {_n_paths(deep.size)}: deep {_num(d)}, linear {_num(li)} episodes "
            f"(per path: deep {', '.join(_num(x) for x in deep)}; "
            f"linear {', '.join(_num(x) for x in lin)})"
        )
    else:
        verdict, text = "not testable", "no sampled-estimator IRL summaries"
    rows.append(
        Finding(
            "Deep IRL converges faster than linear IRL, within 1000 episodes",
            "deep within 1000 episodes, linear about 5000",
            text,
            "mean convergence episode (sampled estimator): deep <= 1000 and deep < linear; "
            "the paper's 5000 for linear is shown, not tested",
            verdict,
        )
    )

    # Success rates from 200 start states (Sec. V-A).
    deep = _irl_values(inputs.irl, "sampled", "deep", "success_rate")
    lin = _irl_values(inputs.irl, "sampled", "linear", "success_rate")
    if deep.size and lin.size:
        d, li = float(np.mean(deep)), float(np.mean(lin))
        verdict = "reproduced" if d >= 0.689 and li >= 0.739 else "not reproduced"
        text = f"deep {100 * d:.1f}%, linear {100 * li:.1f}% (mean over {_n_paths(deep.size)})"
        ex_d = _irl_values(inputs.irl, "exact", "deep", "success_rate")
        ex_l = _irl_values(inputs.irl, "exact", "linear", "success_rate")
        if ex_d.size and ex_l.size:
            text += (
                f"; exact estimator: deep {100 * float(np.mean(ex_d)):.1f}%, "
                f"linear {100 * float(np.mean(ex_l)):.1f}%"
            )
    else:
        verdict, text = "not testable", "no sampled-estimator IRL summaries"
    rows.append(
        Finding(
            "Both IRL policies reach the target from most start states",
            "deep 68.9%, linear 73.9%",
            text,
            "at least as high as the paper's: deep >= 68.9% and linear >= 73.9% "
            "(sampled estimator, mean over paths)",
            verdict,
        )
    )

    # Minimum curvature radii of the three smoothing variants (Sec. II-B).
    curv: dict[str, list[float]] = {k: [] for k in ("conv_cubic", "cubic", "linear")}
    for p in _sorted_keys(inputs.planning):
        c = (inputs.planning[p] or {}).get("curvature_mm") or {}
        if all(k in c for k in curv):
            for k in curv:
                curv[k].append(_float(c[k]))
    if curv["linear"]:
        m = {k: float(np.mean(v)) for k, v in curv.items()}
        verdict = "reproduced" if m["conv_cubic"] > m["cubic"] > m["linear"] else "not reproduced"
        text = (
            f"{_num(m['conv_cubic'])} / {_num(m['cubic'])} / {_num(m['linear'])} mm "
            f"(mean over {_n_paths(len(curv['linear']))})"
        )
    else:
        verdict, text = "not testable", "no curvature radii"
    rows.append(
        Finding(
            "Convolution + cubic spline gives the largest minimum curvature radius, "
            "then cubic spline, then linear interpolation",
            "1.01 / 0.33 / 0.02 (unit not stated)",
            text,
            "same ordering conv+cubic > cubic > linear; the values are not comparable, "
            "since the paper does not state its unit",
            verdict,
        )
    )

    # LMS prediction error, no-disturbance task (Sec. V-B).
    pe = _values(inputs.trials, "prediction_error_mm", task=1)
    if pe.size:
        mean_pe, sd = _mean_sd(pe)
        verdict = "reproduced" if 0.86 - 0.35 <= mean_pe <= 0.86 + 0.35 else "not reproduced"
        text = f"{_num(mean_pe)} ± {_num(sd)} mm (mean ± SD over {pe.size} task-1 trials)"
        if mean_pe < 0.86 - 0.35:
            text += "; below the paper's range, i.e. a more accurate prediction than the paper's"
    else:
        verdict, text = "not testable", "no prediction errors in task 1"
    rows.append(
        Finding(
            "The LMS predicts the operator's input to within about a millimetre",
            "0.86 ± 0.35 mm",
            text,
            "this run's mean within the paper's mean ± 1 SD, [0.51, 1.21] mm",
            verdict,
        )
    )

    def paired(
        finding: str,
        paper: str,
        metric: str,
        checks: Sequence[tuple[str, str, str]],
        lower: bool,
        what: str,
    ) -> None:
        results = [_compare(st, task, metric, b, o, lower) for task, b, o in checks]
        rows.append(
            Finding(
                finding,
                paper,
                "; ".join(t for _, t in results),
                f"in each case Dunn (Bonferroni) p < 0.05 and the median {what}",
                _combine([r for r, _ in results]),
            )
        )

    paired(
        "Auto has less path error than none in both tasks",
        "p = 1e-7 (task 1), 2e-7 (task 2)",
        "path_error_mm_s",
        (("1", "auto", "none"), ("2", "auto", "none")),
        lower=True,
        what="of auto lower than that of none",
    )
    paired(
        "Auto has less path error than simple without disturbance",
        "p = 0.0349 (task 1)",
        "path_error_mm_s",
        (("1", "auto", "simple"),),
        lower=True,
        what="of auto lower than that of simple",
    )
    paired(
        "Simple is faster than auto in both tasks",
        "p = 0.0373 (task 1), 0.0186 (task 2)",
        "completion_time_s",
        (("1", "simple", "auto"), ("2", "simple", "auto")),
        lower=True,
        what="completion time of simple lower than that of auto",
    )
    paired(
        "Auto is smoother than none and simple under disturbance",
        "p = 0.0058 (vs none), 0.0349 (vs simple), task 2",
        "ldlj",
        (("2", "auto", "none"), ("2", "auto", "simple")),
        lower=False,
        what="LDLJ of auto higher (closer to 0) than the other's",
    )

    ms = st.get(("1", "ldlj"))
    if ms is None or math.isnan(ms.kruskal.p):
        verdict, text = "not testable", "task 1: no LDLJ statistics"
    else:
        verdict = "reproduced" if ms.kruskal.p >= 0.05 else "not reproduced"
        text = (
            f"task 1: Kruskal-Wallis H = {_num(ms.kruskal.statistic)}, "
            f"p = {_p(ms.kruskal.p)} {ms.kruskal.stars}"
        )
    rows.append(
        Finding(
            "The mode has no effect on smoothness without disturbance",
            "no significant effect (task 1)",
            text,
            "Kruskal-Wallis p >= 0.05 for LDLJ in task 1 (as in the paper, no significant "
            "effect; not an equivalence test)",
            verdict,
        )
    )
    return tuple(rows)


# ------------------------------------------------------------------ figures


def _png(fig: Figure, dpi: int = 100) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return _uri(buf.getvalue())


def _uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _array(d: Mapping[str, Any], key: str, shape: tuple[int | None, ...], where: str) -> FloatArray:
    if key not in d:
        raise DataError(f"{where}: missing {key!r}")
    a = np.asarray(d[key], dtype=np.float64)
    if a.ndim != len(shape) or any(
        s is not None and s != n for s, n in zip(shape, a.shape, strict=True)
    ):
        want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
        raise DataError(f"{where}: {key!r} should have shape {want}, got {a.shape}")
    return a


def _fig_learning_curves(irl: Mapping[Any, Any]) -> list[tuple[str, str]]:
    from cosurg.lfd import IRLHistory, plot_learning_curves

    out = []
    for p in _sorted_keys(irl):
        hist = (irl[p] or {}).get("histories") or {}
        curves = {}
        for alg in ("deep", "linear"):
            if alg in hist:
                h = _array(hist, alg, (None, 4), f"irl[{p}]['histories']")
                n = len(h)  # this contract's columns: episode, return, grad_norm, elapsed_s
                curves[alg] = IRLHistory(h[:, 0].astype(np.int64), h[:, 1], h[:, 2], h[:, 3],
                                         np.full(n, np.nan), np.zeros(n, np.bool_))  # fmt: skip
        if not curves:
            continue
        fig = plot_learning_curves(curves, title=f"path {p}, sampled estimator")
        out.append((f"path {p}", _png(fig, dpi=120)))
    return out


def _fig_paths(planning: Mapping[Any, Any]) -> list[tuple[str, str]]:
    from cosurg.planning import PotentialField, plot_planned_path

    out = []
    for p in _sorted_keys(planning):
        d = planning[p] or {}
        where = f"planning[{p}]"
        raw = _array(d, "raw_mm", (None, 3), where)
        smooth = _array(d, "smooth_mm", (None, 3), where)
        fig = plot_planned_path(raw, smooth, PotentialField(smooth))
        if "reference_mm" in d:
            ref = _array(d, "reference_mm", (None, 3), where)
            ax3 = fig.axes[0]
            ax3.plot(*ref.T, ":", color="k", lw=1.2, label="demonstration (reference)")
            ax3.legend(loc="upper center", bbox_to_anchor=(0.5, 0.02), ncol=2, fontsize=8)
        out.append((f"path {p}", _png(fig, dpi=80)))
    return out


def _fig_representative(rep: Mapping[str, Any]) -> str:
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    t = _array(rep, "t", (None,), "representative")
    n = t.size
    alpha = _array(rep, "alpha", (n,), "representative")
    rule = np.asarray(rep.get("rule"))
    if rule.shape != (n,) or not np.issubdtype(rule.dtype, np.integer):
        raise DataError(f"representative: 'rule' should be ({n},) integers, got {rule.shape}")
    measured = _array(rep, "measured", (n, 3), "representative")
    reference = _array(rep, "reference", (None, 3), "representative")
    planned = _array(rep, "planned", (None, 3), "representative")

    fig = Figure(figsize=(13.0, 4.8))
    gs = fig.add_gridspec(
        1, 2, width_ratios=(1.25, 1.0), left=0.06, right=0.98, bottom=0.24, top=0.92, wspace=0.12
    )
    ax = fig.add_subplot(gs[0])
    edges = np.flatnonzero(np.diff(rule)) + 1
    starts = np.concatenate(([0], edges))
    ends = np.concatenate((edges, [n - 1]))
    for i0, i1 in zip(starts, ends, strict=True):
        r = int(rule[i0])
        colour = _RULES[r][1] if 0 <= r < len(_RULES) else "0.8"
        ax.axvspan(t[i0], t[i1], color=colour, alpha=0.25, lw=0)
    ax.step(t, alpha, where="post", color="k", lw=1.3)
    if "disturbance_t_s" in rep and rep["disturbance_t_s"] is not None:
        ax.axvline(_float(rep["disturbance_t_s"]), color="C3", ls="--", lw=1.0)
    ax.set_xlim(t[0], t[-1])
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("dominance factor α")
    ax.set_title("(a) rule set (band) and α")
    handles = [Patch(color=c, alpha=0.4, label=name) for name, c in _RULES]
    handles.append(Patch(color="k", label="α"))
    if "disturbance_t_s" in rep:
        handles.append(Patch(color="C3", label="step disturbance"))
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=5, fontsize=8)

    ax3 = fig.add_subplot(gs[1], projection="3d")
    ax3.plot(*reference.T, ":", color="k", lw=1.2, label="reference (demonstration)")
    ax3.plot(*planned.T, "-", color="C0", lw=1.5, label="planned (LfD + smoothing)")
    ax3.plot(*measured.T, "-", color="C1", lw=1.2, label="shared control (measured tool)")
    ax3.scatter(*planned[-1], color="C3", marker="*", s=100, depthshade=False)
    ax3.set_xlabel("x [mm]")
    ax3.set_ylabel("y [mm]")
    ax3.set_zlabel("z [mm]")
    ax3.set_box_aspect(tuple(np.ptp(np.vstack([reference, planned, measured]), axis=0) + 1e-6))
    ax3.set_title("(b) shared-control and target trajectories")
    ax3.legend(loc="upper center", bbox_to_anchor=(0.5, 0.02), ncol=2, fontsize=8)
    return _png(fig)


def _fig_metrics(
    trials: Sequence[Mapping[str, Any]], st: Mapping[tuple[str, str], MetricSummary]
) -> str:
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    tasks = sorted({str(r.get("task")) for r in trials})
    fig = Figure(figsize=(14.0, 4.8), layout="constrained")
    axes = fig.subplots(1, len(FIG8_METRICS))
    k = len(DEFAULT_MODES)
    for ax, metric in zip(axes, FIG8_METRICS, strict=True):
        top = -math.inf
        bottom = math.inf
        for ti, task in enumerate(tasks):
            for mi, mode in enumerate(DEFAULT_MODES):
                v = _values(trials, metric, task=task, mode=mode)
                if v.size == 0:
                    continue
                top, bottom = max(top, float(v.max())), min(bottom, float(v.min()))
                bp = ax.boxplot(
                    [v], positions=[ti * (k + 1) + mi], widths=0.7, patch_artist=True,
                    medianprops={"color": "k"}, flierprops={"ms": 3},
                )  # fmt: skip
                bp["boxes"][0].set_facecolor(_MODE_COLOURS.get(mode, "w"))
        if not math.isfinite(top):
            ax.set_title(_LABELS[metric] + " (no data)")
            continue
        span = max(top - bottom, 1e-9)
        level = top + 0.06 * span
        for ti, task in enumerate(tasks):
            ms = st.get((task, metric))
            if ms is None:
                continue
            y = level
            for pr in ms.kruskal.pairwise:
                if (
                    not pr.p_adjusted < 0.05
                    or pr.a not in DEFAULT_MODES
                    or pr.b not in DEFAULT_MODES
                ):
                    continue
                x0 = ti * (k + 1) + DEFAULT_MODES.index(pr.a)
                x1 = ti * (k + 1) + DEFAULT_MODES.index(pr.b)
                ax.plot(
                    [x0, x0, x1, x1], [y, y + 0.02 * span, y + 0.02 * span, y], color="k", lw=0.9
                )
                ax.text((x0 + x1) / 2, y + 0.02 * span, pr.stars, ha="center", va="bottom")
                y += 0.09 * span
        ax.set_xticks([ti * (k + 1) + (k - 1) / 2 for ti in range(len(tasks))])
        ax.set_xticklabels([_TASKS.get(t, f"Task {t}").replace(" (", "\n(") for t in tasks])
        ax.set_title(_LABELS[metric], fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    handles = [Patch(facecolor=_MODE_COLOURS[m], edgecolor="k", label=m) for m in DEFAULT_MODES]
    fig.legend(handles=handles, loc="outside lower center", ncol=k)
    return _png(fig)


# ------------------------------------------------------------------ HTML


@dataclass(frozen=True)
class _Cell:
    text: str
    cls: str = ""


def _table(head: Sequence[str], rows: Iterable[Sequence[str | _Cell]], cls: str = "") -> str:
    e = html.escape
    out = [f'<table class="{cls}">' if cls else "<table>", "<thead><tr>"]
    out += [f"<th>{e(h)}</th>" for h in head]
    out.append("</tr></thead><tbody>")
    for row in rows:
        out.append("<tr>")
        for c in row:
            if isinstance(c, _Cell):
                out.append(f'<td class="{e(c.cls)}">{e(c.text)}</td>')
            else:
                out.append(f"<td>{e(c)}</td>")
        out.append("</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _img(uri: str, alt: str) -> str:
    e = html.escape(alt)
    return f'<figure><img src="{uri}" alt="{e}"><figcaption>{e}</figcaption></figure>'


def _para(text: str, cls: str = "") -> str:
    return f'<p class="{cls}">{html.escape(text)}</p>' if cls else f"<p>{html.escape(text)}</p>"


_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0 auto;
max-width:1200px;padding:1em 2em;color:#222;line-height:1.4}
h1{font-size:1.6em;margin-bottom:.2em}h2{border-bottom:2px solid #ddd;padding-bottom:.2em;
margin-top:2em}h3{margin-bottom:.3em}
table{border-collapse:collapse;margin:.5em 0 1em;font-size:.9em}
th,td{border:1px solid #ccc;padding:.25em .5em;text-align:left;vertical-align:top}
th{background:#f3f3f3}tbody tr:nth-child(even){background:#fafafa}
figure{margin:1em 0}img{max-width:100%;height:auto;border:1px solid #eee}
figcaption{font-size:.85em;color:#555}
pre{background:#f6f6f6;padding:.6em;overflow-x:auto;font-size:.8em;max-height:24em}
.banner{background:#fff4d6;border:1px solid #e6c35c;padding:.6em 1em;font-weight:600}
.reproduced{background:#d9f2d9;font-weight:600}
.not-reproduced{background:#f8d7d7;font-weight:600}
.not-testable{background:#e8e8e8;font-weight:600}
.note{color:#555;font-size:.9em}nav ol{columns:2}
.grid{display:grid;grid-template-columns:repeat(auto-fill,minmax(480px,1fr));gap:.5em}
"""


def _section_study(inputs: ReportInputs) -> list[str]:
    s = inputs.study
    simulated = bool(s.get("simulated", True))
    n_part = s.get("n_participants", len({str(r.get("participant")) for r in inputs.trials}))
    out = []
    if simulated:
        out.append(
            _para(
                f"All {n_part} participants of this run are simulated operator models "
                "(cosurg.operators), not people. No result below comes from human "
                "participants; the paper's results do.",
                "banner",
            )
        )
    else:
        out.append(_para(f"{n_part} real participants.", "banner"))
    rows = [
        ("package version", str(s.get("version", "n/a"))),
        ("seed", str(s.get("seed", "n/a"))),
        ("participants", str(n_part)),
        ("trials (study)", str(s.get("n_trials", "n/a"))),
        ("trials in this report", str(len(inputs.trials))),
        ("wall time [s]", _num(s["wall_time_s"]) if "wall_time_s" in s else "n/a"),
    ]
    known = {"version", "seed", "n_participants", "n_trials", "wall_time_s", "config", "simulated"}
    rows += [(str(k), str(v)) for k, v in s.items() if k not in known]
    out.append(_table(("field", "value"), rows))
    if "config" in s:
        cfg = json.dumps(s["config"], indent=1, sort_keys=True, default=str)
        out.append("<h3>Configuration</h3><pre>" + html.escape(cfg) + "</pre>")
    return out


def _section_learning(inputs: ReportInputs) -> list[str]:
    out = []
    curves = _fig_learning_curves(inputs.irl)
    if curves:
        out.append(
            _para(
                "Return of eq. (12) per episode of the sampled estimator (Algorithm 1), "
                "as in the paper's Fig. 6.",
                "note",
            )
        )
        out.append('<div class="grid">')
        out += [_img(uri, f"Learning curves, {name}") for name, uri in curves]
        out.append("</div>")
    else:
        out.append(_para("No learning histories in this run."))
    rows = []
    for p in _sorted_keys(inputs.irl):
        for est in ("exact", "sampled"):
            for alg in ("deep", "linear"):
                s = ((inputs.irl[p] or {}).get(est) or {}).get(alg)
                if s is None:
                    continue
                reached = s.get("reached_target")
                rows.append(
                    (
                        str(p),
                        est,
                        _ALGORITHMS.get(alg, alg),
                        f"{100 * _float(s.get('success_rate')):.1f}%"
                        if s.get("success_rate") is not None
                        else "n/a",
                        _num(s.get("demo_match")),
                        "n/a" if reached is None else ("yes" if reached else "no"),
                        _num(s.get("convergence_episode")),
                        _num(s.get("wall_s")),
                    )
                )
    out.append("<h3>IRL summary</h3>")
    if rows:
        out.append(
            _table(
                (
                    "path", "estimator", "algorithm", "success rate (200 starts)",
                    "demo match", "reached target", "convergence episode", "wall [s]",
                ),
                rows,
            )
        )  # fmt: skip
    else:
        out.append(_para("No IRL summaries in this run."))
    return out


def _section_paths(inputs: ReportInputs) -> list[str]:
    if not inputs.planning:
        return [_para("No planned paths in this run.")]
    out = [
        _para(
            "(a) raw cell-centre path of the learned policy and the smoothed path "
            "(convolution + cubic spline); (b) a slice of the potential field (eq. 6-8) "
            "with realignment trajectories started 8 mm off the path.",
            "note",
        )
    ]
    out += [_img(uri, f"Planned path, {name}") for name, uri in _fig_paths(inputs.planning)]
    rows = []
    for p in _sorted_keys(inputs.planning):
        c = (inputs.planning[p] or {}).get("curvature_mm") or {}
        rows.append(
            (str(p), _num(c.get("linear")), _num(c.get("cubic")), _num(c.get("conv_cubic")))
        )
    out.append("<h3>Minimum curvature radius [mm]</h3>")
    out.append(_table(("path", "linear", "cubic spline", "convolution + cubic spline"), rows))
    return out


def _section_representative(inputs: ReportInputs) -> list[str]:
    rep = inputs.representative
    if not rep:
        return [_para("No representative trial in this run.")]
    task = str(rep.get("task", 2))
    what = (
        f"participant {rep.get('participant', 'n/a')}, {_TASKS.get(task, f'task {task}')}, "
        f"mode {rep.get('mode', 'auto')}"
    )
    if "trial" in rep:
        what += f", trial {rep['trial']}"
    return [_para(what), _img(_fig_representative(rep), f"Fig. 7: {what}")]


def _section_metrics(
    inputs: ReportInputs, st: Mapping[tuple[str, str], MetricSummary]
) -> list[str]:
    if not inputs.trials:
        return [_para("No trials in this run.")]
    return [
        _para(
            "Bars: Dunn's multiple comparisons (Bonferroni) after Kruskal-Wallis, shown only "
            "for pairs with p < 0.05; * p < 0.05, ** p < 0.01, *** p < 0.001. Completion "
            "times of trials that never reached the target are left out.",
            "note",
        ),
        _img(_fig_metrics(inputs.trials, st), "Fig. 8: metrics by mode and task"),
    ]


def _group_text(ms: MetricSummary, mode: str) -> str:
    for g in ms.groups:
        if g.mode == mode:
            if g.n == 0:
                return "no data"
            return f"{_num(g.median)} [{_num(g.q1)}, {_num(g.q3)}] (n = {g.n})"
    return "no data"


def _pair_text(pr: PairwiseResult | None, effect: str) -> str:
    if pr is None:
        return "n/a"
    return f"p = {_p(pr.p_adjusted)} {pr.stars}, {effect} = {_num(pr.effect_size)}"


def _section_statistics(inputs: ReportInputs, stats: Sequence[MetricSummary]) -> list[str]:
    if not stats:
        return [_para("No statistics: too few trials.")]
    pairs = [("none", "simple"), ("none", "auto"), ("simple", "auto")]
    out = [
        _para(
            "Medians [Q1, Q3] per mode. Kruskal-Wallis across modes over all trials (the "
            "paper's analysis), effect size ε²; Dunn's multiple comparisons with Bonferroni "
            "adjustment, effect size Cliff's δ (> 0: first mode larger). Friedman over "
            "(participant, trial) blocks measured under every mode (within-subject), effect "
            "size Kendall's W; Wilcoxon signed-rank post-hoc, Bonferroni, effect size "
            "matched-pairs rank-biserial r. * p < 0.05, ** p < 0.01, *** p < 0.001.",
            "note",
        )
    ]
    tasks = list(dict.fromkeys(str(s.task) for s in stats))
    for task in tasks:
        rows_kw: list[list[str]] = []
        rows_fr: list[list[str]] = []
        for ms in (s for s in stats if str(s.task) == task):
            kw, fr = ms.kruskal, ms.friedman
            label = _LABELS.get(ms.metric, ms.metric)
            rows_kw.append(
                [label]
                + [_group_text(ms, m) for m in DEFAULT_MODES]
                + [
                    f"H({kw.df}) = {_num(kw.statistic)}",
                    f"{_p(kw.p)} {kw.stars}",
                    _num(kw.effect_size),
                ]
                + [_pair_text(_pair(kw.pairwise, a, b), "δ") for a, b in pairs]
                + [kw.note]
            )
            rows_fr.append(
                [label, str(fr.n), f"χ²({fr.df}) = {_num(fr.statistic)}", f"{_p(fr.p)} {fr.stars}",
                 _num(fr.effect_size)]
                + [_pair_text(_pair(fr.pairwise, a, b), "r") for a, b in pairs]
                + [fr.note]
            )  # fmt: skip
        out.append(f"<h3>{html.escape(_TASKS.get(task, f'Task {task}'))}</h3>")
        out.append(
            _table(
                ["metric", *(f"{m}: median [IQR]" for m in DEFAULT_MODES), "Kruskal-Wallis",
                 "p", "ε²", *(f"Dunn {a}–{b}" for a, b in pairs), "note"],
                rows_kw,
            )
        )  # fmt: skip
        out.append(
            _table(
                ["metric", "blocks", "Friedman", "p", "Kendall's W",
                 *(f"Wilcoxon {a}–{b}" for a, b in pairs), "note"],
                rows_fr,
            )
        )  # fmt: skip
    if not any("completion_time_s" in r for r in inputs.trials):
        return out
    # Trials that never reached the target have no completion time (NaN or None).
    rows = []
    for task in sorted({str(r.get("task")) for r in inputs.trials}):
        cells = [_TASKS.get(task, f"Task {task}")]
        for mode in DEFAULT_MODES:
            sel = [r for r in inputs.trials if str(r.get("task")) == task and r.get("mode") == mode]
            miss = sum(1 for r in sel if not math.isfinite(_float(r.get("completion_time_s"))))
            cells.append(f"{miss} of {len(sel)}")
        rows.append(cells)
    out.append("<h3>Trials that never reached the target (completion time NaN)</h3>")
    out.append(_table(["task", *DEFAULT_MODES], rows))
    return out


def _section_prediction(inputs: ReportInputs) -> list[str]:
    if not inputs.trials:
        return [_para("No trials in this run.")]
    pe = _values(inputs.trials, "prediction_error_mm", task=1)
    out = [
        _para(
            f"LMS prediction error, task 1 (no disturbance), all modes: {_pm(pe, ' mm')} "
            "(mean ± SD over trials; the paper: 0.86 ± 0.35 mm)."
        )
    ]
    rows = []
    for task in sorted({str(r.get("task")) for r in inputs.trials}):
        for mode in DEFAULT_MODES:
            sel = {"task": task, "mode": mode}
            rows.append(
                (
                    _TASKS.get(task, f"Task {task}"),
                    mode,
                    _pm(_values(inputs.trials, "prediction_error_mm", **sel)),
                    _pm(_values(inputs.trials, "alpha_mean", **sel)),
                    _pm(_values(inputs.trials, "alpha_share_above_half", **sel)),
                    _pm(_values(inputs.trials, "rule_switches", **sel)),
                )
            )
    out.append(
        _table(
            ("task", "mode", "prediction error [mm]", "mean α", "time share α > 0.5",
             "rule-set switches"),
            rows,
        )
    )  # fmt: skip
    out.append(_para("Mean ± SD over trials.", "note"))
    return out


def _section_findings(findings: Sequence[Finding]) -> list[str]:
    counts = {
        v: sum(f.verdict == v for f in findings)
        for v in ("reproduced", "not reproduced", "not testable")
    }
    rows = [
        (f.finding, f.paper, f.this_run, f.criterion, _Cell(f.verdict, f.verdict.replace(" ", "-")))
        for f in findings
    ]
    return [
        _para(
            f"{counts['reproduced']} reproduced, {counts['not reproduced']} not reproduced, "
            f"{counts['not testable']} not testable. Each row is decided from this run's "
            "numbers by the criterion shown. Comparisons of modes use Kruskal-Wallis with "
            "Dunn's multiple comparisons, as the paper does; the Friedman and Wilcoxon "
            "tables above are the within-subject check."
        ),
        _table(("finding", "paper", "this run", "criterion", "verdict"), rows, "findings"),
    ]


def _section_questionnaire(inputs: ReportInputs) -> list[str]:
    answers = [
        a if isinstance(a, LikertAnswer) else LikertAnswer(**a) for a in inputs.questionnaire
    ]
    if not answers:
        why = (
            "the participants of this run are simulated, and simulated participants give "
            "no answers; questionnaires are recorded only in studies with real participants."
            if inputs.study.get("simulated", True)
            else "no answers were recorded in this study."
        )
        return [_para(f"no questionnaire data: {why}")]
    out = [
        _para(
            "5-point Likert scale, 5 = strongly agree. "
            + "; ".join(f"{k}: '{v}'" for k, v in LIKERT_STATEMENTS.items())
        )
    ]
    rows = []
    for key in LIKERT_STATEMENTS:
        for mode in DEFAULT_MODES:
            v = np.asarray(
                [a.score for a in answers if a.statement == key and a.mode == mode], float
            )
            rows.append((key, mode, _pm(v)))
    out.append(_table(("statement", "mode", "score, mean ± SD"), rows))
    return out


def build_report(inputs: ReportInputs, out_path: str | os.PathLike[str]) -> Path:
    """Write the self-contained HTML report of a study.

    Args:
        inputs: what the runner collected (see :class:`ReportInputs`).
        out_path: the file to write, or an existing directory (then
            ``report.html`` in it). Written atomically (temporary file + rename).

    Returns:
        The path of the report.

    Raises:
        DataError: an input array has the wrong shape or a required key is missing.
    """
    t0 = time.perf_counter()
    path = Path(out_path)
    if path.is_dir():
        path = path / "report.html"
    stats = tuple(inputs.stats) or _compute_stats(inputs.trials)
    st = _index(stats)
    builders: dict[str, Callable[[], list[str]]] = {
        "study": lambda: _section_study(inputs),
        "learning": lambda: _section_learning(inputs),
        "paths": lambda: _section_paths(inputs),
        "representative": lambda: _section_representative(inputs),
        "metrics": lambda: _section_metrics(inputs, st),
        "statistics": lambda: _section_statistics(inputs, stats),
        "prediction": lambda: _section_prediction(inputs),
        "findings": lambda: _section_findings(evaluate_findings(inputs, stats)),
        "questionnaire": lambda: _section_questionnaire(inputs),
    }
    body = []
    for anchor, title in SECTIONS:
        body.append(f'<section id="{anchor}"><h2>{html.escape(title)}</h2>')
        body += builders[anchor]()
        body.append("</section>")
    nav = "".join(f'<li><a href="#{a}">{html.escape(t)}</a></li>' for a, t in SECTIONS)
    version = html.escape(str(inputs.study.get("version", "")))
    doc = (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>cosurg study report</title><style>{_CSS}</style></head><body>"
        f'<h1>cosurg study report</h1><p class="note">cosurg {version}; shared control '
        "with learning from demonstration, against the paper's Sec. V.</p>"
        f"<nav><ol>{nav}</ol></nav>"
        + "".join(body)
        + f'<p class="note">Report built in {time.perf_counter() - t0:.1f} s.</p>'
        "</body></html>\n"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(doc, encoding="utf-8")
    os.replace(tmp, path)
    return path
