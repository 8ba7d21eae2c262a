"""Planning: from the learned policy to a smoothed path and its potential field (Sec. II-B).

* :mod:`~cosurg.planning.rollout`: greedy rollout of a learned policy, cell path in mm.
* :mod:`~cosurg.planning.smoothing`: kernel convolution + cubic spline, curvature radius.
* :mod:`~cosurg.planning.polyline`: closest point, distance, tangent, arc-length progress.
* :mod:`~cosurg.planning.potential_field`: the potential field of eq. (6)-(8).
* :mod:`~cosurg.planning.figures`: Fig. 2 (imports matplotlib only when called).
"""

from cosurg.planning.figures import plot_planned_path, realignment_trajectories
from cosurg.planning.polyline import Closest, Polyline
from cosurg.planning.potential_field import FieldConfig, PotentialField
from cosurg.planning.rollout import (
    DemoPlan,
    PlannedPath,
    Rollout,
    plan_from_demonstration,
    plan_path,
    rollout_policy,
)
from cosurg.planning.smoothing import (
    SmoothingComparison,
    compare_smoothing,
    convolve_path,
    cubic_spline,
    curvature_radii,
    min_curvature_radius,
    resample_polyline,
    smooth_path,
)

__all__ = [
    "Closest",
    "DemoPlan",
    "FieldConfig",
    "Polyline",
    "PlannedPath",
    "PotentialField",
    "Rollout",
    "SmoothingComparison",
    "compare_smoothing",
    "convolve_path",
    "cubic_spline",
    "curvature_radii",
    "min_curvature_radius",
    "plan_from_demonstration",
    "plan_path",
    "plot_planned_path",
    "realignment_trajectories",
    "resample_polyline",
    "rollout_policy",
    "smooth_path",
]
