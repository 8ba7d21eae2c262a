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

Callbacks run on the transport's own threads. :func:`fill` and :func:`payload` are the
one mapping between payloads and messages (both ROS versions' messages have the same
fields); each transport adds only the header stamp, whose type differs.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

KINDS = ("pose", "joints", "twist", "state", "string")


def fill(m: Any, kind: str, p: tuple[Any, ...]) -> None:
    """Fill message ``m`` of ``kind`` from payload ``p`` (all but the header stamp)."""
    if kind == "pose":
        pos, ori = m.pose.position, m.pose.orientation
        pos.x, pos.y, pos.z, ori.x, ori.y, ori.z, ori.w = p[0].tolist()
    elif kind == "joints":
        m.name = list(p[0])
        m.position = np.asarray(p[1], float).tolist()
        if len(p) > 2:
            m.velocity = np.asarray(p[2], float).tolist()
    elif kind == "twist":
        lin, ang = m.twist.linear, m.twist.angular
        lin.x, lin.y, lin.z, ang.x, ang.y, ang.z = p[0].tolist()
    elif kind == "state":
        m.state, m.is_homed, m.is_busy = str(p[0]), bool(p[1]), bool(p[2])
    else:
        m.string = str(p[0])


def payload(m: Any, kind: str) -> tuple[Any, ...]:
    """The payload of message ``m`` of ``kind`` (the inverse of :func:`fill`)."""
    if kind == "pose":
        a, o = m.pose.position, m.pose.orientation
        return (np.array([a.x, a.y, a.z, o.x, o.y, o.z, o.w]),)
    if kind == "joints":
        return tuple(m.name), np.array(m.position, float), np.array(m.velocity, float)
    if kind == "twist":
        a, o = m.twist.linear, m.twist.angular
        return (np.array([a.x, a.y, a.z, o.x, o.y, o.z]),)
    if kind == "state":
        return m.state, m.is_homed, m.is_busy
    return (m.string,)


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
