"""The settings of a trial (:class:`TaskConfig`): one dotted path per setting
(``task.shared.horizon``, ``task.field.k_att1``), as a sweep names them."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from cosurg.control.arbitration import ARBITRATIONS, check_arbitration_mode
from cosurg.control.prediction import LMSConfig
from cosurg.control.shared import SharedControlConfig
from cosurg.errors import ConfigError
from cosurg.planning.potential_field import FieldConfig
from cosurg.robot.registry import registered_robots
from cosurg.task.mapping import BOX_CENTRE_DEPTH_M, TaskFrame
from cosurg.workspace import Workspace

__all__ = ["MODES", "REFERENCES", "TaskConfig"]

FloatArray = NDArray[np.float64]

MODES = tuple(ARBITRATIONS)
"""The three modes of Sec. IV-B: ``"none"``, ``"simple"``, ``"auto"``."""
REFERENCES = ("planned", "demonstration")
"""Values of :attr:`TaskConfig.reference`: the path shown to the operator."""


@dataclass(frozen=True)
class TaskConfig:
    """Settings of a trial. Every setting has one dotted path (``task.shared.horizon``).

    Attributes:
        period_s: control period [s] (10 ms, the dVRK ROS bridge rate).
        time_limit_s: a trial ends unsuccessful after this long [s].
        target_radius_mm: success when the measured tip is this close to the target [mm].
        disturbance_mm: size of the step disturbance [mm] (paper: 10 mm).
        disturbance_t_s: when it starts [s] (paper: t = 3 s).
        motion_scale: master-to-task motion scale (0.2; dVRK ForceDimension: 0.4). The
            task does not apply it: simulated operators give task-frame positions with
            the scale already applied (it is here so a run records it, and for
            :class:`~cosurg.task.mapping.Teleoperation` of live devices).
        backend: robot backend name (one of ``registered_robots()``).
        shared: the shared-control tick: ``horizon`` (m of Algorithm 2),
            ``max_speed_mm_s`` (the command's rate limit) and ``arbitration``
            (``alpha`` of ``"simple"`` and the start of ``"auto"``, ``alpha_min``,
            ``alpha_max``, ``thresholds_mm`` of the rule sets, ``fuzzy``); each
            trial's mode replaces ``arbitration.mode``.
        field: the potential field of eq. (6)-(8) (gains and the autonomy step).
        lms: the LMS predictor of eq. (10)-(11).
        workspace: the task box [mm]; the tool is kept inside it.
        box_depth_m: depth of the box's centre below the RCM [m] (task frame placement).
        reference: the path shown to the operator, and the one the study's metrics
            measure against: ``"planned"`` (default), the smoothed LfD path the
            autonomy follows (the paper's "target trajectory", Fig. 7b), or
            ``"demonstration"``, the recorded demonstration it was learned from. The
            default is ``"planned"`` because the rule-set thresholds (0.2 / 0.4 mm)
            and the direction error are distances to the planned path: shown the
            demonstration, which lies about 1 mm from it, a perfect operator sits in
            the aggressive rule set and the autonomy pulls them off their own path.
    """

    period_s: float = 0.01
    time_limit_s: float = 30.0
    target_radius_mm: float = 1.0
    disturbance_mm: float = 10.0
    disturbance_t_s: float = 3.0
    motion_scale: float = 0.2
    backend: str = "kinematic"
    shared: SharedControlConfig = dataclasses.field(default_factory=SharedControlConfig)
    field: FieldConfig = dataclasses.field(default_factory=FieldConfig)
    lms: LMSConfig = dataclasses.field(default_factory=LMSConfig)
    workspace: Workspace = dataclasses.field(default_factory=Workspace)
    box_depth_m: float = BOX_CENTRE_DEPTH_M
    reference: str = "planned"

    def __post_init__(self) -> None:
        if self.reference not in REFERENCES:
            raise ConfigError(
                f"task reference: expected one of {REFERENCES}, got {self.reference!r}"
            )
        for name in ("period_s", "time_limit_s", "target_radius_mm", "motion_scale"):
            v = getattr(self, name)
            if not (_is_real(v) and math.isfinite(v) and v > 0.0):
                raise ConfigError(f"task {name}: expected a finite value > 0, got {v!r}")
        for name in ("disturbance_mm", "disturbance_t_s"):
            v = getattr(self, name)
            if not (_is_real(v) and math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"task {name}: expected a finite value >= 0, got {v!r}")
        if self.time_limit_s < self.period_s:
            raise ConfigError(
                f"task time_limit_s: expected >= period_s = {self.period_s} s, "
                f"got {self.time_limit_s}"
            )
        if self.backend not in registered_robots():
            raise ConfigError(
                f"task backend: expected one of {registered_robots()}, got {self.backend!r}"
            )
        for name, cls in (
            ("shared", SharedControlConfig),
            ("field", FieldConfig),
            ("lms", LMSConfig),
            ("workspace", Workspace),
        ):
            v = getattr(self, name)
            if not isinstance(v, cls):
                raise ConfigError(f"task {name}: expected a {cls.__name__}, got {v!r}")
        self.task_frame()

    @property
    def n_ticks_max(self) -> int:
        """Ticks in ``time_limit_s`` (the size of the record buffers)."""
        return max(1, round(self.time_limit_s / self.period_s))

    def shared_control(self, mode: str) -> SharedControlConfig:
        """The controller's settings for one mode."""
        check_arbitration_mode(mode)  # the three MODES, or "learned:FILE"
        return replace(self.shared, arbitration=replace(self.shared.arbitration, mode=mode))

    def shown_path(self, demonstration_mm: FloatArray, planned_mm: FloatArray) -> FloatArray:
        """The path shown to the operator, per :attr:`reference`: (M, 3) [mm]."""
        return planned_mm if self.reference == "planned" else demonstration_mm

    def task_frame(self) -> TaskFrame:
        """The task-to-base transform for this workspace."""
        return TaskFrame.under_rcm(self.workspace, self.box_depth_m)


def _is_real(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)
