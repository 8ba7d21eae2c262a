"""The study report: one self-contained ``report.html`` beside the paper (Sec. V, Fig. 2, 6-8).

:func:`build_report` turns a :class:`ReportInputs` (what a finished study holds) into
an HTML file that opens offline: CSS inline, figures embedded as base64 PNG data
URIs, no scripts, fonts or links outside the file. It contains the study header,
the IRL learning curves and summary (Fig. 6), the planned paths (Fig. 2), the
representative auto trial (Fig. 7), the box plots of the three metrics (Fig. 8),
the statistics tables, the LMS prediction error and alpha statistics, the table
"the paper's findings against this run" (:mod:`cosurg.study.findings`), what a sweep
found about reproducing them (``ReportInputs.sweep``) and the questionnaire. A study
with modes beyond the paper's three (``StudyConfig.modes``, e.g. ``learned:policy``)
has them in every figure and table that compares modes, and a table of each added
mode against the paper's modes.

Nothing is invented: every number comes from the inputs, every finding is decided
from this run's numbers by the criterion printed beside it, and a finding whose
data are missing is "not testable". Questionnaire answers exist only for real
participants (:class:`LikertAnswer`); for simulated ones the report says so.

The figures are :mod:`cosurg.study.figures`; a figure drawn once per learned path is
one entry of :data:`PATH_FIGURES`.
"""

from __future__ import annotations

import html
import json
import math
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cosurg.study import figures
from cosurg.study.findings import (
    SIGNIFICANCE,
    Finding,
    as_float,
    evaluate_findings,
    fmt_num,
    fmt_p,
    mean_sd,
    mode_comparisons,
    trial_values,
)
from cosurg.study.html import Cell, img, page, para, png_uri, table
from cosurg.study.inputs import REPORT_METRICS, ReportInputs, Representative, compute_stats
from cosurg.study.protocol import LIKERT_STATEMENTS, LikertAnswer
from cosurg.study.stats import DEFAULT_MODES, MetricSummary, PairwiseResult
from cosurg.study.sweep_output import reproduce_section, write_atomic

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from cosurg.study.paths import LearnedPath

__all__ = [
    "LIKERT_STATEMENTS",
    "PATH_FIGURES",
    "REPORT_METRICS",
    "SECTIONS",
    "LikertAnswer",
    "PathFigure",
    "ReportInputs",
    "Representative",
    "build_report",
]

FloatArray = NDArray[np.float64]

_ALGORITHMS: dict[str, str] = {"deep": "MaxEnt Deep IRL", "linear": "MaxEnt IRL"}
_TASKS = figures.TASK_LABELS
_LABELS = figures.METRIC_LABELS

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
    ("reproduce", "What it takes to reproduce the paper"),
    ("questionnaire", "Questionnaire"),
)
"""(anchor, heading) of every section, in order."""


@dataclass(frozen=True)
class PathFigure:
    """A figure drawn once per learned path, in the section ``section``."""

    section: str
    draw: Callable[[LearnedPath], Figure]
    alt: str
    dpi: int


PATH_FIGURES: tuple[PathFigure, ...] = (
    PathFigure("learning", figures.learning_curves, "Learning curves", 120),
    PathFigure("paths", figures.planned_path, "Planned path", 80),
)
"""The per-path figures of the report: adding one is one entry here."""


def _index(stats: Iterable[MetricSummary]) -> dict[tuple[str, str], MetricSummary]:
    return {(str(s.task), s.metric): s for s in stats}


def _pair(pairs: Sequence[PairwiseResult], a: str, b: str) -> PairwiseResult | None:
    for pr in pairs:
        if {pr.a, pr.b} == {a, b}:
            return pr
    return None


def _pm(a: FloatArray, unit: str = "") -> str:
    m, sd = mean_sd(a)
    if math.isnan(m):
        return "n/a"
    return f"{fmt_num(m)} ± {fmt_num(sd)}{unit} (n = {a.size})"


_num = fmt_num
_p = fmt_p
_float = as_float


_REFERENCE_TEXT = {
    "planned": "planned (the smoothed LfD path the autonomy follows)",
    "demonstration": "demonstration (the recorded demonstration the path was learned from)",
}


def _ldlj_lowpass(study: Mapping[str, Any]) -> str:
    cfg = study.get("config")
    if not isinstance(cfg, Mapping) or "ldlj_lowpass_hz" not in cfg:
        return "n/a"
    v = cfg["ldlj_lowpass_hz"]
    return "none (standard formula)" if v is None else f"{v:g} (zero-phase Butterworth)"


def _section_study(inputs: ReportInputs) -> list[str]:
    s = inputs.study
    simulated = bool(s.get("simulated", True))
    n_part = s.get("n_participants", len({str(r.get("participant")) for r in inputs.trials}))
    out = []
    if simulated:
        out.append(
            para(
                f"All {n_part} participants of this run are simulated operator models "
                "(cosurg.operators), not people. No result below comes from human "
                "participants; the paper's results do.",
                "banner",
            )
        )
    else:
        out.append(para(f"{n_part} real participants.", "banner"))
    rows = [
        ("package version", str(s.get("version", "n/a"))),
        ("seed", str(s.get("seed", "n/a"))),
        ("participants", str(n_part)),
        ("trials (study)", str(s.get("n_trials", "n/a"))),
        ("trials in this report", str(len(inputs.trials))),
        ("wall time [s]", _num(s["wall_time_s"]) if "wall_time_s" in s else "n/a"),
        ("reference path (shown to the operator; the metrics measure against it)",
         _REFERENCE_TEXT.get(str(inputs.task_setting("reference")), "n/a")),
        ("LDLJ low-pass [Hz]", _ldlj_lowpass(s)),
    ]  # fmt: skip
    known = {"version", "seed", "n_participants", "n_trials", "wall_time_s", "config", "simulated"}
    rows += [(str(k), str(v)) for k, v in s.items() if k not in known]
    out.append(table(("field", "value"), rows))
    if "config" in s:
        cfg = json.dumps(s["config"], indent=1, sort_keys=True, default=str)
        out.append("<h3>Configuration</h3><pre>" + html.escape(cfg) + "</pre>")
    return out


def _path_figures(inputs: ReportInputs, section: str) -> list[str]:
    out = []
    for spec in (f for f in PATH_FIGURES if f.section == section):
        for p in sorted(inputs.paths):
            fig = spec.draw(inputs.paths[p])
            out.append(img(png_uri(fig, dpi=spec.dpi), f"{spec.alt}, path {p}"))
    return out


def _section_learning(inputs: ReportInputs) -> list[str]:
    out = []
    curves = _path_figures(inputs, "learning")
    if curves:
        out.append(
            para(
                "Return of eq. (12) per episode of the sampled estimator (Algorithm 1), "
                "as in the paper's Fig. 6.",
                "note",
            )
        )
        out.append('<div class="grid">')
        out += curves
        out.append("</div>")
    else:
        out.append(para("No learning histories in this run."))
    rows = []
    for p in sorted(inputs.paths):
        lp = inputs.paths[p]
        for est in ("exact", "sampled"):
            for alg in ("deep", "linear"):
                run = lp.runs(est).get(alg)
                if run is None:
                    continue
                s = run.summary
                rows.append(
                    (
                        str(p),
                        est,
                        _ALGORITHMS.get(alg, alg),
                        f"{100 * s.success_rate:.1f}%",
                        _num(s.demo_match),
                        "yes" if s.reached_target else "no",
                        _num(s.convergence_episode),
                        _num(s.wall_s),
                    )
                )
    out.append("<h3>IRL summary</h3>")
    if rows:
        out.append(
            table(
                (
                    "path", "estimator", "algorithm", "success rate (200 starts)",
                    "demo match", "reached target", "convergence episode", "wall [s]",
                ),
                rows,
            )
        )  # fmt: skip
    else:
        out.append(para("No IRL summaries in this run."))
    return out


def _section_paths(inputs: ReportInputs) -> list[str]:
    if not inputs.paths:
        return [para("No planned paths in this run.")]
    out = [
        para(
            "(a) raw cell-centre path of the learned policy and the smoothed path "
            "(convolution + cubic spline); (b) a slice of the potential field (eq. 6-8) "
            "with realignment trajectories started 8 mm off the path.",
            "note",
        )
    ]
    out += _path_figures(inputs, "paths")
    rows = []
    for p in sorted(inputs.paths):
        c = inputs.paths[p].curvature
        rows.append((str(p), _num(c.linear_mm), _num(c.cubic_mm), _num(c.conv_cubic_mm)))
    out.append("<h3>Minimum curvature radius [mm]</h3>")
    out.append(table(("path", "linear", "cubic spline", "convolution + cubic spline"), rows))
    return out


def _section_representative(inputs: ReportInputs) -> list[str]:
    rep = inputs.representative
    if rep is None:
        return [para("No representative trial in this run.")]
    task = str(rep.task)
    what = (
        f"participant {rep.participant}, {_TASKS.get(task, f'task {task}')}, "
        f"mode {rep.mode}, trial {rep.path}"
    )
    fig = figures.representative_trial(rep)
    return [para(what), img(png_uri(fig), f"Fig. 7: {what}")]


def _section_metrics(
    inputs: ReportInputs, st: Mapping[tuple[str, str], MetricSummary]
) -> list[str]:
    if not inputs.trials:
        return [para("No trials in this run.")]
    return [
        para(
            "Bars: Dunn's multiple comparisons (Bonferroni) after Kruskal-Wallis, shown only "
            "for pairs with p < 0.05; * p < 0.05, ** p < 0.01, *** p < 0.001. Completion "
            "times of trials that never reached the target are left out.",
            "note",
        ),
        img(
            png_uri(figures.metrics_by_mode(inputs.trials, st, inputs.modes)),
            "Fig. 8: metrics by mode and task",
        ),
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
        return [para("No statistics: too few trials.")]
    modes = inputs.modes
    pairs = list(combinations(modes, 2))
    out = [
        para(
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
                + [_group_text(ms, m) for m in modes]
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
            table(
                ["metric", *(f"{m}: median [IQR]" for m in modes), "Kruskal-Wallis",
                 "p", "ε²", *(f"Dunn {a}–{b}" for a, b in pairs), "note"],
                rows_kw,
            )
        )  # fmt: skip
        out.append(
            table(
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
        for mode in modes:
            sel = [r for r in inputs.trials if str(r.get("task")) == task and r.get("mode") == mode]
            miss = sum(1 for r in sel if not math.isfinite(_float(r.get("completion_time_s"))))
            cells.append(f"{miss} of {len(sel)}")
        rows.append(cells)
    out.append("<h3>Trials that never reached the target (completion time NaN)</h3>")
    out.append(table(["task", *modes], rows))
    return out


def _section_prediction(inputs: ReportInputs) -> list[str]:
    if not inputs.trials:
        return [para("No trials in this run.")]
    pe_hand = trial_values(inputs.trials, "prediction_error_hand_mm", task=1)
    pe = trial_values(inputs.trials, "prediction_error_mm", task=1)
    m = inputs.task_setting("shared", "horizon")
    scale = inputs.task_setting("motion_scale")
    out = [
        para(
            "LMS prediction error, task 1 (no disturbance), all modes: "
            f"{_pm(pe_hand, ' mm')} in the hand frame, before motion scaling (the paper: "
            f"0.86 ± 0.35 mm, of the human inputs to the interface); {_pm(pe, ' mm')} in "
            f"the task frame (motion scale {scale if scale is not None else 'n/a'}). Each "
            "trial's error is the mean over its ticks of the distance between the hand "
            f"position predicted k ticks ahead and the one that followed, k = 1..{m} "
            "(the horizon m); mean ± SD over trials."
        )
    ]
    rows = []
    for task in sorted({str(r.get("task")) for r in inputs.trials}):
        for mode in inputs.modes:
            sel = {"task": task, "mode": mode}
            rows.append(
                (
                    _TASKS.get(task, f"Task {task}"),
                    mode,
                    _pm(trial_values(inputs.trials, "prediction_error_hand_mm", **sel)),
                    _pm(trial_values(inputs.trials, "prediction_error_mm", **sel)),
                    _pm(trial_values(inputs.trials, "alpha_mean", **sel)),
                    _pm(trial_values(inputs.trials, "alpha_share_above_half", **sel)),
                    _pm(trial_values(inputs.trials, "rule_switches", **sel)),
                )
            )
    out.append(
        table(
            ("task", "mode", "prediction error, hand frame [mm]",
             "prediction error, task frame [mm]", "mean α", "time share α > 0.5",
             "rule-set switches"),
            rows,
        )
    )  # fmt: skip
    out.append(para("Mean ± SD over trials.", "note"))
    return out


def _section_added_modes(inputs: ReportInputs, stats: Sequence[MetricSummary]) -> list[str]:
    """Each mode beyond the paper's three against the paper's (Dunn over all modes)."""
    added = [m for m in inputs.modes if m not in DEFAULT_MODES]
    if not added:
        return []
    paper = [m for m in inputs.modes if m in DEFAULT_MODES]
    out = [
        "<h3>The added modes against the paper's</h3>",
        para(
            f"{', '.join(added)} against {', '.join(paper) or 'no paper mode'}: median of "
            "the added mode vs the other's, Dunn's multiple comparisons (Bonferroni) after "
            f"Kruskal-Wallis over all {len(inputs.modes)} modes of this run. better/worse: "
            f"p < {SIGNIFICANCE:g}, by the medians (lower path error and time, higher LDLJ "
            "are better); otherwise no significant difference. The paper's findings above "
            "are decided within the paper's three modes, as in the paper.",
            "note",
        ),
    ]
    rows = []
    for mode in added:
        for c in mode_comparisons(stats, mode, paper, figures.FIG8_METRICS):
            rows.append(
                (
                    c.mode,
                    _TASKS.get(c.task, f"Task {c.task}"),
                    _LABELS.get(c.metric, c.metric),
                    c.other,
                    f"{_num(c.median)} vs {_num(c.other_median)}",
                    "n/a" if math.isnan(c.p_adjusted) else f"{_p(c.p_adjusted)} {c.stars}",
                    Cell(c.verdict, c.verdict.replace(" ", "-")),
                )
            )
    out.append(
        table(("mode", "task", "metric", "against", "median vs median", "Dunn p", "verdict"),
               rows, "findings")
    )  # fmt: skip
    return out


def _section_findings(findings: Sequence[Finding]) -> list[str]:
    counts = {
        v: sum(f.verdict == v for f in findings)
        for v in ("reproduced", "not reproduced", "not testable")
    }
    rows = [
        (f.finding, f.paper, f.this_run, f.criterion, Cell(f.verdict, f.verdict.replace(" ", "-")))
        for f in findings
    ]
    return [
        para(
            f"{counts['reproduced']} reproduced, {counts['not reproduced']} not reproduced, "
            f"{counts['not testable']} not testable. Each row is decided from this run's "
            "numbers by the criterion shown. Comparisons of modes use Kruskal-Wallis with "
            "Dunn's multiple comparisons, as the paper does; the Friedman and Wilcoxon "
            "tables above are the within-subject check."
        ),
        table(("finding", "paper", "this run", "criterion", "verdict"), rows, "findings"),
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
        return [para(f"no questionnaire data: {why}")]
    out = [
        para(
            "5-point Likert scale, 5 = strongly agree. "
            + "; ".join(f"{k}: '{v}'" for k, v in LIKERT_STATEMENTS.items())
        )
    ]
    rows = []
    for key in LIKERT_STATEMENTS:
        for mode in inputs.modes:
            v = np.asarray(
                [a.score for a in answers if a.statement == key and a.mode == mode], float
            )
            rows.append((key, mode, _pm(v)))
    out.append(table(("statement", "mode", "score, mean ± SD"), rows))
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
    stats = tuple(inputs.stats) or compute_stats(inputs.trials, inputs.modes)
    st = _index(stats)
    builders: dict[str, Callable[[], list[str]]] = {
        "study": lambda: _section_study(inputs),
        "learning": lambda: _section_learning(inputs),
        "paths": lambda: _section_paths(inputs),
        "representative": lambda: _section_representative(inputs),
        "metrics": lambda: _section_metrics(inputs, st),
        "statistics": lambda: _section_statistics(inputs, stats),
        "prediction": lambda: _section_prediction(inputs),
        "findings": lambda: (
            _section_findings(evaluate_findings(inputs.numbers(stats)))
            + _section_added_modes(inputs, stats)
        ),
        "reproduce": lambda: reproduce_section(inputs.sweep, inputs.study.get("version")),
        "questionnaire": lambda: _section_questionnaire(inputs),
    }
    body = []
    for anchor, title in SECTIONS:
        body.append(f'<section id="{anchor}"><h2>{html.escape(title)}</h2>')
        body += builders[anchor]()
        body.append("</section>")
    nav = "".join(f'<li><a href="#{a}">{html.escape(t)}</a></li>' for a, t in SECTIONS)
    version = html.escape(str(inputs.study.get("version", "")))
    doc = page(
        "cosurg study report",
        f'<p class="note">cosurg {version}; shared control with learning from demonstration, '
        "against the paper's Sec. V.</p>"
        f"<nav><ol>{nav}</ol></nav>"
        + "".join(body)
        + f'<p class="note">Report built in {time.perf_counter() - t0:.1f} s.</p>',
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, doc)
    return path
