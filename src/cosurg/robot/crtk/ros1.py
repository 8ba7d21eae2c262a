"""ROS 1 (Debian's rospy) transport, and the ``crtk-ros1`` robot backend.

Imported only when used: ``make_robot("crtk-ros1", namespace="PSM1")``. Needs
``make ros`` (Debian's ROS 1 packages reachable from the venv, ``crtk_msgs``
generated). Binds 127.0.0.1 unless ``ROS_IP``/``ROS_HOSTNAME`` say otherwise;
the master is ``ROS_MASTER_URI``.
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Callable
from typing import Any

from cosurg.errors import RobotError
from cosurg.robot.crtk.client import CRTKArm
from cosurg.robot.crtk.transport import fill, payload

_DEBIAN = "/usr/lib/python3/dist-packages"
_init_lock = threading.Lock()


def _import_ros1() -> Any:
    os.environ.setdefault("ROS_IP", "127.0.0.1")
    os.environ.setdefault("ROS_HOSTNAME", "127.0.0.1")
    if _DEBIAN not in sys.path:
        sys.path.append(_DEBIAN)
    try:
        import rospy
    except ImportError as err:
        raise RobotError(
            f"ROS 1 is not available ({err}): run 'make ros' (Debian python3-rospy "
            "and a .pth file reaching /usr/lib/python3/dist-packages)"
        ) from err
    from cosurg.robot.crtk.msggen import ensure_crtk_msgs

    ensure_crtk_msgs()
    return rospy


class Ros1Transport:
    """A rospy node (one per process, shared) with this object's topics.

    Args:
        node_name: the node's name (made unique with a suffix).
    """

    def __init__(self, node_name: str = "cosurg") -> None:
        rospy = self._rospy = _import_ros1()
        import crtk_msgs.msg as crtk
        from geometry_msgs.msg import PoseStamped, TwistStamped
        from sensor_msgs.msg import JointState

        self._cls = {
            "pose": PoseStamped,
            "joints": JointState,
            "twist": TwistStamped,
            "state": crtk.OperatingState,
            "string": crtk.StringStamped,
        }
        with _init_lock:
            if not rospy.core.is_initialized():
                import rosgraph

                uri = rosgraph.get_master_uri()
                if not rosgraph.Master("/cosurg", master_uri=uri).is_online():
                    raise RobotError(
                        f"ROS 1: no master at ROS_MASTER_URI={uri}; start one bound to "
                        "loopback: rosmaster --core -p PORT (with ROS_IP=127.0.0.1)"
                    )
                try:
                    rospy.init_node(node_name, anonymous=True, disable_signals=True)
                except Exception as err:
                    raise RobotError(
                        f"ROS 1: cannot start a node ({err}); is a master running"
                        f" at {os.environ.get('ROS_MASTER_URI')}?"
                    ) from err
        self._topics: list[Any] = []
        self._pubs: dict[str, Any] = {}

    def now(self) -> float:
        return float(self._rospy.get_time())

    def publisher(self, topic: str, kind: str, latched: bool = False) -> Callable[..., None]:
        rospy = self._rospy
        cls = self._cls[kind]
        pub = rospy.Publisher(topic, cls, queue_size=10, latch=latched, tcp_nodelay=True)
        self._topics.append(pub)
        self._pubs[topic] = pub
        Time = rospy.Time

        def publish(stamp: float, *p: Any) -> None:
            if not pub.impl or pub.impl.closed:
                return
            m = cls()  # new each time: rospy serializes it later, on its own thread
            m.header.stamp = Time.from_sec(stamp)
            fill(m, kind, p)
            pub.publish(m)

        return publish

    def subscribers(self, topic: str) -> int:
        pub = self._pubs.get(topic)
        return 0 if pub is None or not pub.impl else int(pub.get_num_connections())

    def subscribe(self, topic: str, kind: str, callback: Callable[..., Any]) -> None:
        def cb(m: Any) -> None:
            callback(m.header.stamp.to_sec(), *payload(m, kind))

        sub = self._rospy.Subscriber(topic, self._cls[kind], cb, queue_size=10, tcp_nodelay=True)
        self._topics.append(sub)

    def close(self) -> None:
        for t in self._topics:
            t.unregister()
        self._topics.clear()
        self._pubs.clear()


class CrtkRos1PSM(CRTKArm):
    """A CRTK arm (a dVRK PSM, or ``cosurg serve-crtk --ros 1``) over ROS 1.

    Args:
        namespace, **options: see :class:`~cosurg.robot.crtk.client.CRTKArm`
            (``kinematics=``, ``q0=``, ``enable=``, timeouts).
    """

    name = "crtk-ros1"

    def __init__(self, namespace: str = "PSM1", **options: Any) -> None:
        super().__init__(Ros1Transport("cosurg_client"), namespace, **options)
