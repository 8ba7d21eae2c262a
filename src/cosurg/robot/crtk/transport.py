"""What the CRTK client and server need from a ROS version: a small Protocol.

:mod:`cosurg.robot.crtk.ros1` and :mod:`cosurg.robot.crtk.ros2` implement it;
everything else (:mod:`~cosurg.robot.crtk.client`, :mod:`~cosurg.robot.crtk.server`)
is written once against it, with plain Python/NumPy payloads:

=========  ===================================  ======================================
kind       ROS message                          payload (after ``stamp`` [s])
=========  ===================================  ======================================
pose       geometry_msgs/PoseStamped            (7,) ``[x, y, z, qx, qy, qz, qw]``
joints     sensor_msgs/JointState               names, position (n,), velocity (n,)
twist      geometry_msgs/TwistStamped           (6,) ``[vx, vy, vz, wx, wy, wz]``
state      crtk_msgs/OperatingState             state, is_homed, is_busy
string     crtk_msgs/StringStamped              the string
=========  ===================================  ======================================

Callbacks run on the transport's own threads.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

KINDS = ("pose", "joints", "twist", "state", "string")


class Transport(Protocol):
    """A ROS node, reduced to what CRTK needs."""

    def now(self) -> float:
        """The node's clock [s] (stamps are compared against it)."""
        ...

    def publisher(self, topic: str, kind: str, latched: bool = False) -> Callable[..., None]:
        """A function ``publish(stamp, *payload)`` for ``topic``."""
        ...

    def subscribers(self, topic: str) -> int:
        """How many subscribers this transport's publisher on ``topic`` has (0 if none)."""
        ...

    def subscribe(self, topic: str, kind: str, callback: Callable[..., Any]) -> None:
        """Call ``callback(stamp, *payload)`` for every message on ``topic``."""
        ...

    def close(self) -> None:
        """Drop this transport's publishers and subscribers. Idempotent."""
        ...
