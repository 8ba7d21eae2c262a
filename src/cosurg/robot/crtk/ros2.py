"""ROS 2 (PyPI ``ros-rclpy`` wheels) transport, and the ``crtk-ros2`` robot backend.

Imported only when used. ROS 2's Python message packages (``std_msgs`` ...) share
their names with ROS 1's, so ROS 2 lives in its own environment: ``make ros``
builds ``.venv/ros2`` (or ``pip install 'cosurg[ros2]'`` in a venv without ROS 1).

Interfaces: ``geometry_msgs``/``sensor_msgs`` as on ROS 1. ``operating_state``
and ``state_command`` use ``crtk_msgs/msg/OperatingState`` and ``StringStamped``
when a ROS 2 build of ``crtk_msgs`` is importable (a dVRK ROS 2 workspace). No
PyPI wheel provides one (checked: ``ros-crtk-msgs``, ``crtk-msgs``: none; PyPI's
``crtk`` is unrelated), and this environment has no rosidl build, so otherwise
both travel as ``std_msgs/msg/String`` stand-ins, which only cosurg's transport
reads (a stock ROS 2 CRTK client does not match the type):

* ``<ns>/operating_state``: ``data = "<state> <is_homed> <is_busy> <stamp>"``, e.g.
  ``"ENABLED 1 0 1765879200.125"``: the state word, ``1``/``0``, ``1``/``0``, and
  the stamp in seconds (Python ``repr`` of the float);
* ``<ns>/state_command``: ``data`` = the command word (``enable``, ``disable``,
  ``home``, ``unhome``, ``pause``, ``resume``); no stamp, the receiver's clock
  stamps it on arrival.

DDS discovery multicasts: confine ROS 2 processes (a network namespace with only
loopback, ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, set here by default).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from typing import Any

from cosurg.errors import RobotError
from cosurg.robot.crtk.client import CRTKArm
from cosurg.robot.crtk.transport import fill, payload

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


#: Topics whose messages must all arrive, in order (the rest stream: only the latest matters;
#: cosurg sends the jaw only when it changes).
_RELIABLE = ("move_cp", "move_jp", "jaw/servo_jp", "jaw/move_jp")
#: Topics published on change and latched (TRANSIENT_LOCAL), as the dVRK does.
_LATCHED = ("operating_state", "state_command")


def _topic_qos(topic: str, latched: bool = False) -> str:
    """The QoS class of ``topic``: ``latched``, ``reliable`` or ``stream``."""
    if latched or topic.endswith(_LATCHED):
        return "latched"
    return "reliable" if topic.endswith(_RELIABLE) else "stream"


class Ros2Transport:
    """An rclpy node spun by a background executor (one per process, shared).

    QoS: the streaming topics (``measured_*``, ``setpoint_*``, ``servo_cp``,
    ``servo_jp``) are subscribed BEST_EFFORT, KEEP_LAST 1: a late callback gets the
    newest sample, never a backlog of stale ones, and no lost sample holds later ones
    back. Their publishers stay RELIABLE (KEEP_LAST 1), so default-QoS subscribers
    (``ros2 topic echo``, a dVRK's tools) still match. ``move_*`` and ``jaw/servo_jp``
    (sent on change) are RELIABLE, depth 10; ``operating_state`` and ``state_command``
    RELIABLE, TRANSIENT_LOCAL (latched). One ``SingleThreadedExecutor`` thread runs
    every callback (callbacks only store data; a multi-threaded executor adds thread
    hand-offs per message). With RELIABLE depth 10 and a MultiThreadedExecutor, a
    loaded 2-core machine showed ``measured_cp`` gaps of 0.3-1 s (measured).
    """

    def __init__(self, node_name: str = "cosurg") -> None:
        global _executor
        rclpy = self._rclpy = _import_rclpy()
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        with _lock:
            if not rclpy.ok():
                from rclpy.signals import SignalHandlerOptions

                # Signals stay the process's (serve-crtk stops cleanly on SIGTERM).
                rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
            if _executor is None:
                _executor = SingleThreadedExecutor()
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
        reliable, keep_last = ReliabilityPolicy.RELIABLE, HistoryPolicy.KEEP_LAST
        self._qos = {
            "latched": QoSProfile(
                depth=1,
                history=keep_last,
                reliability=reliable,
                durability=DurabilityPolicy.TRANSIENT_LOCAL,
            ),
            "reliable": QoSProfile(depth=10, history=keep_last, reliability=reliable),
            "stream": QoSProfile(
                depth=1, history=keep_last, reliability=ReliabilityPolicy.BEST_EFFORT
            ),
            "stream_pub": QoSProfile(depth=1, history=keep_last, reliability=reliable),
        }
        self._pubs: dict[str, Any] = {}
        self._closed = False

    def now(self) -> float:
        return float(self.node.get_clock().now().nanoseconds) * 1e-9

    def publisher(self, topic: str, kind: str, latched: bool = False) -> Callable[..., None]:
        cls = self._cls[kind]
        qos = _topic_qos(topic, latched)
        pub = self.node.create_publisher(
            cls, topic, self._qos["stream_pub" if qos == "stream" else qos]
        )
        self._pubs[topic] = pub
        stand_in = kind in ("state", "string") and not self._crtk
        ok = self._rclpy.ok

        def publish(stamp: float, *p: Any) -> None:
            if self._closed or not ok():  # after close, or a signal shut rclpy down
                return
            m = cls()
            if stand_in:
                m.data = _stand_in(kind, stamp, p)
            else:
                sec = int(stamp // 1)
                m.header.stamp.sec = sec
                m.header.stamp.nanosec = int(round((stamp - sec) * 1e9))
                fill(m, kind, p)
            pub.publish(m)

        return publish

    def subscribers(self, topic: str) -> int:
        pub = self._pubs.get(topic)
        return 0 if pub is None else int(pub.get_subscription_count())

    def subscribe(self, topic: str, kind: str, callback: Callable[..., Any]) -> None:
        stand_in = kind in ("state", "string") and not self._crtk

        def cb(m: Any) -> None:
            if stand_in:
                callback(*_from_stand_in(kind, m.data, self.now()))
            else:
                stamp = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
                callback(stamp, *payload(m, kind))

        self.node.create_subscription(self._cls[kind], topic, cb, self._qos[_topic_qos(topic)])

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            if _executor is not None:
                _executor.remove_node(self.node)
            self.node.destroy_node()


def _stand_in(kind: str, stamp: float, p: tuple[Any, ...]) -> str:
    """The ``std_msgs/String`` text standing in for OperatingState / StringStamped."""
    if kind == "state":
        return f"{p[0]} {int(bool(p[1]))} {int(bool(p[2]))} {stamp!r}"
    return str(p[0])


def _from_stand_in(kind: str, data: str, now: float) -> tuple[Any, ...]:
    """(stamp, *payload) from a stand-in's text (a command string has no stamp: ``now``)."""
    if kind == "state":
        state, homed, busy, stamp = data.split()
        return float(stamp), state, homed == "1", busy == "1"
    return now, data


class CrtkRos2PSM(CRTKArm):
    """A CRTK arm (a dVRK PSM on ROS 2, or ``cosurg serve-crtk --ros 2``) over ROS 2.

    Args:
        namespace, **options: see :class:`~cosurg.robot.crtk.client.CRTKArm`
            (``kinematics=``, ``q0=``, ``enable=``, timeouts).
    """

    name = "crtk-ros2"

    def __init__(self, namespace: str = "PSM1", **options: Any) -> None:
        super().__init__(Ros2Transport("cosurg_client"), namespace, **options)
