"""Robot backends by name: the one place that names concrete backends.

Backends are registered as ``"module:Class"`` strings and imported only when
made, so ``import cosurg.robot`` never imports MuJoCo.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

from cosurg.errors import RobotError
from cosurg.robot.base import RobotBackend

_REGISTRY: dict[str, str | Callable[..., RobotBackend]] = {
    "kinematic": "cosurg.robot.kinematic:KinematicPSM",
    "mujoco": "cosurg.robot.mujoco_backend:MujocoPSM",
    # CRTK arms over ROS (a dVRK, or `cosurg serve-crtk`): not simulators, need a live arm.
    "crtk-ros1": "cosurg.robot.crtk.ros1:CrtkRos1PSM",
    "crtk-ros2": "cosurg.robot.crtk.ros2:CrtkRos2PSM",
}

#: Backends that simulate the arm in-process (the others talk to a real or served arm).
SIMULATED_ROBOTS = ("kinematic", "mujoco")


def register_robot(name: str, factory: str | Callable[..., RobotBackend]) -> None:
    """Register a backend under ``name``: a callable or a lazy ``"module:Class"`` path."""
    if not name or name in _REGISTRY:
        raise RobotError(f"robot backend name {name!r} is empty or already registered")
    _REGISTRY[name] = factory


def registered_robots() -> tuple[str, ...]:
    """Names of all registered backends, in registration order."""
    return tuple(_REGISTRY)


def make_robot(name: str = "kinematic", **kwargs: Any) -> RobotBackend:
    """Create a robot backend by name.

    Args:
        name: a name from :func:`registered_robots` ("kinematic", "mujoco",
            "crtk-ros1", "crtk-ros2").
        **kwargs: passed to the backend (e.g. ``q0=``, ``kinematics=``; for the
            CRTK arms ``namespace="PSM1"``, ``enable=``).

    Raises:
        RobotError: unknown name, or the backend's package is not installed.
    """
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise RobotError(
            f"unknown robot backend {name!r}; expected one of {', '.join(registered_robots())}"
        ) from None
    if isinstance(factory, str):
        module_name, _, attr = factory.partition(":")
        try:
            module = importlib.import_module(module_name)
        except ImportError as err:
            raise RobotError(
                f"robot backend {name!r} is unavailable: {err} "
                f"(for mujoco: pip install 'cosurg[mujoco]'; for crtk-ros1: "
                f"make ros; for crtk-ros2: the cosurg[ros2] extra)"
            ) from err
        factory = getattr(module, attr)
    backend = factory(**kwargs)
    return backend
