"""The outcome and metrics of one trial record: the ``trials`` columns of the store.

Computed in the trial workers, on the measured tool path: path error against the
reference (the demonstration shown to the operator), completion time to the target
radius, LDLJ and SPARC of the tool speed over the trial (a trial ends when the tool
reaches the target), the LMS prediction error of the hand positions (the record's
``predicted_hand`` against the hand positions that followed, averaged over the
horizon k = 1..m, m = ``task_config.shared.horizon``) in the task frame and in the
hand frame (before motion scaling: the task-frame error divided by
``task_config.motion_scale``, the paper's "human inputs to the interface"), and the α
statistics. The reference is the path shown to the operator
(:meth:`~cosurg.task.config.TaskConfig.shown_path`).

A metric that is undefined for a trial is NaN (stored as NULL): the documented cases
are a trial too short for it (speed needs 3 tool positions, LDLJ 4 speed samples,
the α statistics 2 ticks) and :class:`~cosurg.study.metrics.UndefinedMetricError`
(no motion, a flat spectrum). Any other :class:`~cosurg.errors.DataError` is a bad
record and propagates.
"""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cosurg.study import metrics as M
from cosurg.validate import as_points_mm

if TYPE_CHECKING:
    from cosurg.task.config import TaskConfig
    from cosurg.task.trajectory_follow import TrialRecord

__all__ = ["trial_outcome"]

FloatArray = NDArray[np.float64]


def _or_nan(f: Any, *args: Any) -> Any:
    """``f(*args)``, or None where the metric is undefined for the trial."""
    try:
        return f(*args)
    except M.UndefinedMetricError:
        return None


def trial_outcome(
    record: TrialRecord,
    reference_mm: FloatArray,
    task_config: TaskConfig,
    *,
    ldlj_lowpass_hz: float | None = None,
) -> dict[str, Any]:
    """Outcome and metrics of one trial record (the ``trials`` columns).

    The tool path is the start (``reference_mm[0]``, where the trial puts the tool) at
    t = 0 followed by ``record.measured`` at ``record.t + period_s`` (the time each row
    is measured). The trial ends when the target is reached, so the smoothness metrics
    cover the whole movement.

    Args:
        record: the trial's record.
        reference_mm: (M, 3) reference path [mm]; its last point is the target.
        task_config: the configuration the trial ran with.
        ldlj_lowpass_hz: the low-pass cut-off passed to :func:`~cosurg.study.metrics.ldlj`
            (None: the unfiltered standard formula).

    Returns:
        Column -> value; metrics that are undefined for the trial are NaN (None for
        ``rule_switches``).

    Raises:
        DataError: the record or the reference is malformed (not a metric that is
            undefined, a bad input).
    """
    ref = as_points_mm(reference_mm, "reference_mm", min_points=1)
    dt = float(task_config.period_s)
    t = np.concatenate([[0.0], np.asarray(record.t, dtype=np.float64) + dt])
    p = np.vstack([ref[:1], as_points_mm(record.measured, "record.measured", min_points=1)])
    d = np.asarray(record.disturbance_vector_mm, dtype=np.float64).reshape(3)
    n_ticks = int(record.t.shape[0])
    out: dict[str, Any] = {
        "success": bool(record.success),
        "duration_s": float(t[-1]),
        "n_ticks": n_ticks,
        "disturbance_x_mm": d[0],
        "disturbance_y_mm": d[1],
        "disturbance_z_mm": d[2],
    }
    t = M._times(t, p.shape[0])  # p (>= 2 rows), t and ref validated once, for the metrics
    pe = M._path_error(p, t, ref)
    out["path_error_mm_s"], out["path_error_mm2"] = pe.time_mm_s, pe.arc_mm2
    out["completion_time_s"] = M._completion_time(p, t, ref[-1], task_config.target_radius_mm)
    ldlj = sparc = None
    if p.shape[0] >= 3:  # a speed profile needs three positions
        speed = M._speed(p, t)
        ldlj = _or_nan(functools.partial(M.ldlj, lowpass_hz=ldlj_lowpass_hz), speed, dt)
        sparc = _or_nan(M.sparc, speed, 1.0 / dt)
    out["ldlj"] = math.nan if ldlj is None else ldlj
    out["sparc"] = math.nan if sparc is None else sparc
    hand = np.asarray(record.hand, dtype=np.float64)
    pred_err = M.prediction_error(record.predicted_hand, hand)
    out["prediction_error_mm"] = pred_err
    out["prediction_error_hand_mm"] = pred_err / float(task_config.motion_scale)
    a = _or_nan(M.alpha_stats, record.alpha, record.rule, record.t)
    out["alpha_mean"] = math.nan if a is None else a.mean
    out["alpha_share_above_half"] = math.nan if a is None else a.share_above_half
    out["rule_switches"] = None if a is None else a.n_switches
    return out
