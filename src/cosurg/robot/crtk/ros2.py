"""ROS 2 (PyPI ``ros-rclpy`` wheels) transport, and the ``crtk-ros2`` robot backend.

Imported only when used. ROS 2's Python message packages (``std_msgs`` ...) share
their names with ROS 1's, so ROS 2 lives in its own environment: ``make ros``
builds ``.venv/ros2`` (or ``pip install 'cosurg[ros2]'`` in a venv without ROS 1).

Interfaces: ``geometry_msgs``/``sensor_msgs`` as on ROS 1. ``operating_state``
and ``state_command`` use ``crtk_msgs/msg/OperatingState`` and ``StringStamped``
when a ROS 2 build of ``crtk_msgs`` is importable (a dVRK ROS 2 workspace);
otherwise their std_msgs stand-ins (this environment has no rosidl build):
``std_msgs/String`` holding ``"<STATE> <is_homed 0|1> <is_busy 0|1> <stamp s>"``
and the command string. The stand-ins talk to ``cosurg serve-crtk --ros 2`` only.

DDS discovery multicasts: confine ROS 2 processes (a network namespace with only
loopback, ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, set here by default).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from cosurg.errors import RobotError
from cosurg.robot.crtk.client import CRTKArm
from cosurg.robot.psm import PSMKinematics

_lock = threading.Lock()
_executor: Any = None


def _import_rclpy() -> Any:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    try:
        import rclpy
    except ImportError as err:
        raise RobotError(
            f"ROS 2 is not available ({err}): use the ROS 2 environment made by "
            "'make ros' (.venv/ros2/bin/python), or pip install 'cosurg[ros2]' "
            "in a venv without ROS 1"
        ) from err
    return rclpy


class Ros2Transport:
    """An rclpy node spun by a background executor (one per process, shared)."""

    def __init__(self, node_name: str = "cosurg") -> None:
        global _executor
        rclpy = self._rclpy = _import_rclpy()
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        with _lock:
            if not rclpy.ok():
                from rclpy.signals import SignalHandlerOptions

                # Signals stay the process's (serve-crtk stops cleanly on SIGTERM).
                rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
            if _executor is None:
                _executor = MultiThreadedExecutor(num_threads=2)
                threading.Thread(target=_executor.spin, daemon=True, name="rclpy").start()
        self.node = rclpy.create_node(f"{node_name}_{os.getpid()}_{id(self) % 10_000}")
        _executor.add_node(self.node)
        from geometry_msgs.msg import PoseStamped, TwistStamped
        from sensor_msgs.msg import JointState

        try:
            import crtk_msgs.msg as crtk  # a ROS 2 build, e.g. the dVRK's workspace

            state_cls, string_cls, self._crtk = crtk.OperatingState, crtk.StringStamped, True
        except ImportError:
            from std_msgs.msg import String

            state_cls = string_cls = String
            self._crtk = False
        self._cls = {
            "pose": PoseStamped,
            "joints": JointState,
            "twist": TwistStamped,
            "state": state_cls,
            "string": string_cls,
        }
        self._qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self._latched = QoSProfile(
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self._pubs: dict[str, Any] = {}
        self._closed = False

    def now(self) -> float:
        return float(self.node.get_clock().now().nanoseconds) * 1e-9

    def publisher(self, topic: str, kind: str, latched: bool = False) -> Callable[..., None]:
        cls = self._cls[kind]
        pub = self.node.create_publisher(cls, topic, self._latched if latched else self._qos)
        self._pubs[topic] = pub
        crtk = self._crtk

        ok = self._rclpy.ok

        def publish(stamp: float, *p: Any) -> None:
            if self._closed or not ok():  # after close, or a signal shut rclpy down
                return
            m = cls()
            if kind == "state" and not crtk:
                m.data = f"{p[0]} {int(bool(p[1]))} {int(bool(p[2]))} {stamp!r}"
                pub.publish(m)
                return
            if kind == "string" and not crtk:
                m.data = str(p[0])
                pub.publish(m)
                return
            sec = int(stamp // 1)
            m.header.stamp.sec, m.header.stamp.nanosec = sec, int(round((stamp - sec) * 1e9))
            if kind == "pose":
                v = p[0].tolist()
                pos, ori = m.pose.position, m.pose.orientation
                pos.x, pos.y, pos.z, ori.x, ori.y, ori.z, ori.w = v
            elif kind == "joints":
                m.name = list(p[0])
                m.position = np.asarray(p[1], float).tolist()
                if len(p) > 2:
                    m.velocity = np.asarray(p[2], float).tolist()
            elif kind == "twist":
                v = p[0].tolist()
                lin, ang = m.twist.linear, m.twist.angular
                lin.x, lin.y, lin.z, ang.x, ang.y, ang.z = v
            elif kind == "state":
                m.state, m.is_homed, m.is_busy = str(p[0]), bool(p[1]), bool(p[2])
            else:
                m.string = str(p[0])
            pub.publish(m)

        return publish

    def subscribers(self, topic: str) -> int:
        pub = self._pubs.get(topic)
        return 0 if pub is None else int(pub.get_subscription_count())

    def subscribe(self, topic: str, kind: str, callback: Callable[..., Any]) -> None:
        crtk = self._crtk

        def cb(m: Any) -> None:
            if kind == "state" and not crtk:
                state, homed, busy, stamp = m.data.split()
                callback(float(stamp), state, homed == "1", busy == "1")
                return
            if kind == "string" and not crtk:
                callback(self.now(), m.data)
                return
            stamp = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
            if kind == "pose":
                a, o = m.pose.position, m.pose.orientation
                callback(stamp, np.array([a.x, a.y, a.z, o.x, o.y, o.z, o.w]))
            elif kind == "joints":
                callback(
                    stamp, tuple(m.name), np.array(m.position, float), np.array(m.velocity, float)
                )
            elif kind == "twist":
                a, o = m.twist.linear, m.twist.angular
                callback(stamp, np.array([a.x, a.y, a.z, o.x, o.y, o.z]))
            elif kind == "state":
                callback(stamp, m.state, m.is_homed, m.is_busy)
            else:
                callback(stamp, m.string)

        latched = topic.endswith("operating_state") or topic.endswith("state_command")
        self.node.create_subscription(
            self._cls[kind], topic, cb, self._latched if latched else self._qos
        )

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            if _executor is not None:
                _executor.remove_node(self.node)
            self.node.destroy_node()


class CrtkRos2PSM(CRTKArm):
    """A CRTK arm (a dVRK PSM on ROS 2, or ``cosurg serve-crtk --ros 2``) over ROS 2.

    Args:
        namespace: the arm's namespace (``PSM1``, ...).
        kinematics, q0, **options: see :class:`~cosurg.robot.crtk.client.CRTKArm`.
    """

    name = "crtk-ros2"

    def __init__(
        self,
        namespace: str = "PSM1",
        kinematics: PSMKinematics | None = None,
        q0: Any = None,
        **options: Any,
    ) -> None:
        super().__init__(Ros2Transport("cosurg_client"), namespace, kinematics, q0, **options)
