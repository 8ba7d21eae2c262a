"""The CRTK bridge over ROS: cosurg drives a CRTK arm, and CRTK clients drive cosurg's PSM.

* :mod:`~cosurg.robot.crtk.convert`: the dVRK's tip convention on the wire (the one place).
* :mod:`~cosurg.robot.crtk.transport`: the small transport protocol both ROS versions implement.
* :mod:`~cosurg.robot.crtk.client`: :class:`CRTKArm`, the backend's safety logic (dropout
  hold, stale stamps, rate limit, operating state), written once for both ROS versions.
* :mod:`~cosurg.robot.crtk.ros1`, :mod:`~cosurg.robot.crtk.ros2`: the ``crtk-ros1`` and
  ``crtk-ros2`` backends (rospy from Debian, rclpy from PyPI; imported only when made).
* :mod:`~cosurg.robot.crtk.server`: ``cosurg serve-crtk``, the simulated PSM as a CRTK arm.
* :mod:`~cosurg.robot.crtk.msggen`: ``crtk_msgs`` generated with Debian's genpy.

ROS is imported only inside the backends and the server, so importing this package is light.
"""

from __future__ import annotations

from cosurg._exports import lazy

_LAZY = {
    "CRTKArm": "client",
    "CRTKServer": "server",
    "pose_from_wire": "convert",
    "pose_to_wire": "convert",
    "tip_to_wire": "convert",
    "wire_to_tip": "convert",
}

__all__ = [*_LAZY]
__getattr__, __dir__ = lazy(__name__, _LAZY, globals())
