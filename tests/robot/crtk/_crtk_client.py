"""A minimal client that behaves like the dVRK's crtk_python_client (``crtk.utils``).

Not a copy: written to the same behaviour, which matters to a server -- a latched
``state_command`` publisher (queue 1), an ``operating_state`` subscriber whose wait for
ENABLED / homed *recurses once per message received*, PyKDL frames for poses.
"""

from __future__ import annotations

import threading
import time

import crtk_msgs.msg
import geometry_msgs.msg
import PyKDL
import rospy


class CrtkStyleArm:
    def __init__(self, ns: str) -> None:
        self.ns = "/" + ns
        self.n_state_msgs = 0
        self._state = crtk_msgs.msg.OperatingState()
        self._event = threading.Event()
        self._cp = None
        self._subs = [
            rospy.Subscriber(
                self.ns + "/operating_state", crtk_msgs.msg.OperatingState, self._state_cb
            ),
            rospy.Subscriber(self.ns + "/measured_cp", geometry_msgs.msg.PoseStamped, self._cp_cb),
        ]
        self._state_pub = rospy.Publisher(
            self.ns + "/state_command", crtk_msgs.msg.StringStamped, latch=True, queue_size=1
        )
        self._servo_pub = rospy.Publisher(
            self.ns + "/servo_cp", geometry_msgs.msg.PoseStamped, latch=True, queue_size=1
        )

    def _state_cb(self, msg) -> None:
        self.n_state_msgs += 1
        self._state = msg
        self._event.set()

    def _cp_cb(self, msg) -> None:
        p, o = msg.pose.position, msg.pose.orientation
        self._cp = PyKDL.Frame(
            PyKDL.Rotation.Quaternion(o.x, o.y, o.z, o.w), PyKDL.Vector(p.x, p.y, p.z)
        )

    def _command(self, cmd: str) -> None:
        self._event.clear()
        msg = crtk_msgs.msg.StringStamped()
        msg.string = cmd
        self._state_pub.publish(msg)

    def _wait_for_state(self, expected: str, timeout: float) -> bool:
        if timeout < 0.0:
            return False
        start = time.time()
        if self._event.wait(timeout):
            if self._state.state == expected:
                return True
            self._event.clear()  # one recursion per message, as the stock client does
            return self._wait_for_state(expected, timeout - (time.time() - start))
        return False

    def _wait_for_homed(self, timeout: float) -> bool:
        if timeout < 0.0:
            return False
        start = time.time()
        self._event.clear()
        if self._event.wait(timeout):
            if self._state.is_homed and not self._state.is_busy:
                return True
            return self._wait_for_homed(timeout - (time.time() - start))
        return False

    def enable(self, timeout: float) -> bool:
        if self._state.state == "ENABLED":
            self._command("enable")
            return True
        self._command("enable")
        return self._wait_for_state("ENABLED", timeout)

    def home(self, timeout: float) -> bool:
        if self._state.is_homed:
            self._command("home")
            return True
        self._command("home")
        return self._wait_for_homed(timeout)

    def measured_cp(self) -> PyKDL.Frame:
        return PyKDL.Frame(self._cp)

    def servo_cp(self, f: PyKDL.Frame) -> None:
        m = geometry_msgs.msg.PoseStamped()
        m.header.stamp = rospy.Time.now()
        m.pose.position.x, m.pose.position.y, m.pose.position.z = f.p[0], f.p[1], f.p[2]
        o = m.pose.orientation
        o.x, o.y, o.z, o.w = f.M.GetQuaternion()
        self._servo_pub.publish(m)
