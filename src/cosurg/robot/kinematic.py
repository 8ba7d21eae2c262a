"""The default backend: perfect tracking of the rate-limited setpoint.

The joints are the setpoint: each ``step(dt)`` moves them toward the goal at
no more than the joint speed limits. No dynamics, no noise; deterministic. Its
maths (IK, FK, rate limit) are the compiled kernels of :mod:`cosurg.robot._kernels`,
which the compiled task tick (:mod:`cosurg.task._trial_kernel`) also runs on this
backend's goal and setpoint arrays.
"""

from __future__ import annotations

from numpy.typing import ArrayLike

from cosurg.robot.base import FloatArray, RobotBackend
from cosurg.robot.psm import PSMKinematics


class KinematicPSM(RobotBackend):
    """Rate-limited kinematic PSM.

    Args:
        kinematics: the arm model; default Classic PSM + Large Needle Driver.
        q0: (6,) initial joints, default home.
    """

    name = "kinematic"

    def __init__(
        self, kinematics: PSMKinematics | None = None, q0: ArrayLike | None = None
    ) -> None:
        super().__init__(kinematics, q0)

    def _advance(self, dt: float) -> float:
        self._update_setpoint(dt)
        return dt

    def _read_q(self) -> FloatArray:
        return self._setpoint

    def _read_jaw(self) -> float:
        return float(self._jaw_setpoint)

    def _teleport(self, q: FloatArray, jaw: float) -> None:
        pass  # the joints are the setpoint, already set by reset()
