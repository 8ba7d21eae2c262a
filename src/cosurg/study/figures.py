"""The study report's figures (Fig. 2, 6, 7 and 8); each function returns a Figure.

Figures are bare ``matplotlib.figure.Figure`` objects (no pyplot state); matplotlib
is imported only when a figure is drawn. Inputs are checked here, where they are
drawn: a bad shape is a :class:`~cosurg.errors.DataError` naming the field.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosurg.errors import DataError
from cosurg.study.findings import SIGNIFICANCE, trial_values
from cosurg.study.stats import DEFAULT_MODES, MetricSummary
from cosurg.validate import as_points_mm

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from cosurg.study.paths import LearnedPath
    from cosurg.study.report import Representative

__all__ = [
    "FIG8_METRICS",
    "METRIC_LABELS",
    "TASK_LABELS",
    "learning_curves",
    "metrics_by_mode",
    "planned_path",
    "representative_trial",
]

FloatArray = NDArray[np.float64]

FIG8_METRICS: tuple[str, ...] = ("path_error_mm_s", "completion_time_s", "ldlj")
"""The three metrics of Fig. 8, in panel order."""

METRIC_LABELS: dict[str, str] = {
    "path_error_mm_s": "integrated path error [mm·s]",
    "path_error_mm2": "integrated path error, arc-length form [mm²]",
    "completion_time_s": "completion time [s]",
    "ldlj": "LDLJ (closer to 0 = smoother)",
    "sparc": "SPARC (closer to 0 = smoother)",
}
TASK_LABELS: dict[str, str] = {"1": "Task 1 (no disturbance)", "2": "Task 2 (step disturbance)"}
_MODE_COLOURS: dict[str, str] = {"none": "#9e9e9e", "simple": "#4c72b0", "auto": "#dd8452"}
_EXTRA_COLOURS: tuple[str, ...] = ("#55a868", "#8172b3", "#c44e52", "#937860", "#da8bc3")


def _colour(mode: str, modes: Sequence[str]) -> str:
    """The paper's modes keep their colours; added modes take the next free ones."""
    if mode in _MODE_COLOURS:
        return _MODE_COLOURS[mode]
    extra = [m for m in modes if m not in _MODE_COLOURS]
    return _EXTRA_COLOURS[extra.index(mode) % len(_EXTRA_COLOURS)]


_RULES: tuple[tuple[str, str], ...] = (
    ("conservative", "#4daf4a"),
    ("moderate", "#ffb000"),
    ("aggressive", "#e41a1c"),
)


def learning_curves(lp: LearnedPath) -> Figure:
    """Fig. 6 for one path: eq. (12) return per episode of the sampled runs."""
    from cosurg.lfd import plot_learning_curves

    histories = {a: lp.sampled[a].history for a in ("deep", "linear") if a in lp.sampled}
    return plot_learning_curves(histories, title=f"path {lp.index}, sampled estimator")


def planned_path(lp: LearnedPath) -> Figure:
    """Fig. 2 for one path: raw and smoothed path, a slice of the field, the demonstration."""
    from cosurg.planning import PotentialField, plot_planned_path

    where = f"path {lp.index}"
    raw = as_points_mm(lp.raw_mm, f"{where} raw_mm", min_points=1)
    planned = as_points_mm(lp.planned_mm, f"{where} planned_mm")
    ref = as_points_mm(lp.reference_mm, f"{where} reference_mm")
    fig = plot_planned_path(raw, planned, PotentialField(planned))
    ax3 = fig.axes[0]
    ax3.plot(*ref.T, ":", color="k", lw=1.2, label="demonstration (reference)")
    ax3.legend(loc="upper center", bbox_to_anchor=(0.5, 0.02), ncol=2, fontsize=8)
    return fig


def _series(a: ArrayLike, n: int | None, name: str) -> FloatArray:
    x = np.asarray(a, dtype=np.float64)
    if x.ndim != 1 or (n is not None and x.shape[0] != n):
        want = "(n,)" if n is None else f"({n},)"
        raise DataError(f"representative: {name!r} should have shape {want}, got {x.shape}")
    return x


def representative_trial(rep: Representative) -> Figure:
    """Fig. 7: the rule set and α over time, and the 3-D trajectories of one auto trial."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    t = _series(rep.t, None, "t")
    n = t.size
    alpha = _series(rep.alpha, n, "alpha")
    rule = np.asarray(rep.rule)
    if rule.shape != (n,) or not np.issubdtype(rule.dtype, np.integer):
        raise DataError(f"representative: 'rule' should be ({n},) integers, got {rule.shape}")
    measured = np.asarray(rep.measured, dtype=np.float64)
    if measured.shape != (n, 3):
        raise DataError(
            f"representative: 'measured' should have shape ({n}, 3), got {measured.shape}"
        )
    reference = as_points_mm(rep.reference_mm, "representative reference_mm", min_points=1)
    planned = as_points_mm(rep.planned_mm, "representative planned_mm", min_points=1)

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
    if rep.disturbance_t_s is not None:
        ax.axvline(float(rep.disturbance_t_s), color="C3", ls="--", lw=1.0)
    ax.set_xlim(t[0], t[-1])
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("dominance factor α")
    ax.set_title("(a) rule set (band) and α")
    handles = [Patch(color=c, alpha=0.4, label=name) for name, c in _RULES]
    handles.append(Patch(color="k", label="α"))
    if rep.disturbance_t_s is not None:
        handles.append(Patch(color="C3", label="step disturbance"))
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=5, fontsize=8)

    ax3 = fig.add_subplot(gs[1], projection="3d")
    ax3.plot(*reference.T, ":", color="k", lw=1.2, label="reference (path shown)")
    ax3.plot(*planned.T, "-", color="C0", lw=1.5, label="planned (LfD + smoothing)")
    ax3.plot(*measured.T, "-", color="C1", lw=1.2, label="shared control (measured tool)")
    ax3.scatter(*planned[-1], color="C3", marker="*", s=100, depthshade=False)
    ax3.set_xlabel("x [mm]")
    ax3.set_ylabel("y [mm]")
    ax3.set_zlabel("z [mm]")
    ax3.set_box_aspect(tuple(np.ptp(np.vstack([reference, planned, measured]), axis=0) + 1e-6))
    ax3.set_title("(b) shared-control and target trajectories")
    ax3.legend(loc="upper center", bbox_to_anchor=(0.5, 0.02), ncol=2, fontsize=8)
    return fig


def metrics_by_mode(
    trials: Sequence[Mapping[str, Any]],
    stats: Mapping[tuple[str, str], MetricSummary],
    modes: Sequence[str] = DEFAULT_MODES,
) -> Figure:
    """Fig. 8: box plots of the three metrics by task and mode, Dunn bars for p < 0.05.

    ``modes``: the modes drawn, in order (the paper's three, then any added ones).
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    tasks = sorted({str(r.get("task")) for r in trials})
    fig = Figure(figsize=(14.0, 4.8), layout="constrained")
    axes = fig.subplots(1, len(FIG8_METRICS))
    modes = tuple(modes)
    k = len(modes)
    for ax, metric in zip(axes, FIG8_METRICS, strict=True):
        top = -math.inf
        bottom = math.inf
        for ti, task in enumerate(tasks):
            for mi, mode in enumerate(modes):
                v = trial_values(trials, metric, task=task, mode=mode)
                if v.size == 0:
                    continue
                top, bottom = max(top, float(v.max())), min(bottom, float(v.min()))
                bp = ax.boxplot(
                    [v], positions=[ti * (k + 1) + mi], widths=0.7, patch_artist=True,
                    medianprops={"color": "k"}, flierprops={"ms": 3},
                )  # fmt: skip
                bp["boxes"][0].set_facecolor(_colour(mode, modes))
        if not math.isfinite(top):
            ax.set_title(METRIC_LABELS[metric] + " (no data)")
            continue
        span = max(top - bottom, 1e-9)
        level = top + 0.06 * span
        for ti, task in enumerate(tasks):
            ms = stats.get((task, metric))
            if ms is None:
                continue
            y = level
            for pr in ms.kruskal.pairwise:
                if not pr.p_adjusted < SIGNIFICANCE or pr.a not in modes or pr.b not in modes:
                    continue
                x0 = ti * (k + 1) + modes.index(pr.a)
                x1 = ti * (k + 1) + modes.index(pr.b)
                ax.plot(
                    [x0, x0, x1, x1], [y, y + 0.02 * span, y + 0.02 * span, y], color="k", lw=0.9
                )
                ax.text((x0 + x1) / 2, y + 0.02 * span, pr.stars, ha="center", va="bottom")
                y += 0.09 * span
        ax.set_xticks([ti * (k + 1) + (k - 1) / 2 for ti in range(len(tasks))])
        ax.set_xticklabels([TASK_LABELS.get(t, f"Task {t}").replace(" (", "\n(") for t in tasks])
        ax.set_title(METRIC_LABELS[metric], fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    handles = [Patch(facecolor=_colour(m, modes), edgecolor="k", label=m) for m in modes]
    fig.legend(handles=handles, loc="outside lower center", ncol=k)
    return fig
