"""The dVRK PSM: kinematics, simulated backends behind CRTK names, and their check.

Units are metres and radians. ``make_robot("kinematic")`` (default) is pure
NumPy; ``make_robot("mujoco")`` imports MuJoCo only then.
"""

from __future__ import annotations

from cosurg.robot.base import RobotBackend, rate_limit
from cosurg.robot.checks import check_robot
from cosurg.robot.psm import IKResult, PSMKinematics
from cosurg.robot.registry import make_robot, register_robot, registered_robots

__all__ = [
    "IKResult",
    "PSMKinematics",
    "RobotBackend",
    "check_robot",
    "make_robot",
    "rate_limit",
    "register_robot",
    "registered_robots",
]
