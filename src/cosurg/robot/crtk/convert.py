"""The one place where cosurg's tip pose meets the dVRK's CRTK convention on the wire.

Frames (all in metres on this side; mm live only in the task frame):

* cosurg's *task frame* [mm] maps to the PSM *base frame* [m] in
  :mod:`cosurg.task.mapping` (not here);
* the PSM base frame is the arm's remote centre of motion (RCM), the frame of
  the dVRK's ``local/measured_cp`` (and of ``measured_cp`` when the console
  gives the arm no base frame);
* cosurg's tip frame ``T_base_tip`` is the dVRK's tool-tip frame (the
  ``tooltip_offset`` rotation of LARGE_NEEDLE_DRIVER_400006), translated
  :data:`~cosurg.robot.psm.JAW_TIP_M` = 10.2 mm along its z axis to the jaw tip;
* the dVRK's ``measured_cp``/``servo_cp`` for that tool use the same rotation
  but put the point on the wrist-yaw axis (``tooltip_offset`` has no translation).

So, with ``Tz(d)`` a translation by d along z::

    T_wire = T_base_tip @ Tz(-tip_offset_m)        (cosurg -> dVRK)
    T_base_tip = T_wire @ Tz(+tip_offset_m)        (dVRK -> cosurg)

equivalently ``PSMKinematics(tip_offset_m=0.0).forward(q)`` is what a dVRK
publishes for joints ``q``. Poses travel as (7,) ``[x, y, z, qx, qy, qz, qw]``
(``geometry_msgs/Pose`` order, quaternion unit-norm, w >= 0).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosurg.errors import RobotError
from cosurg.robot.psm import JAW_TIP_M, JOINT_NAMES

FloatArray = NDArray[np.float64]

#: Tip offset of cosurg's tip frame beyond the dVRK's wire point, along the tip's z [m].
TIP_OFFSET_M = JAW_TIP_M
#: Joint names on the wire (dVRK PSM order) and the jaw's.
WIRE_JOINT_NAMES = JOINT_NAMES
JAW_NAME = "jaw"
#: Largest | |q| - 1 | of a wire quaternion that is still accepted (then normalised).
QUAT_NORM_TOL = 1e-3


def tip_to_wire(T_base_tip: ArrayLike, tip_offset_m: float = TIP_OFFSET_M) -> FloatArray:
    """cosurg tip pose (4, 4) [m] -> the dVRK's ``measured_cp``/``servo_cp`` pose (4, 4)."""
    T = np.array(T_base_tip, dtype=np.float64)
    T[:3, 3] -= tip_offset_m * T[:3, 2]
    return T


def wire_to_tip(T_wire: ArrayLike, tip_offset_m: float = TIP_OFFSET_M) -> FloatArray:
    """The dVRK's pose (4, 4) [m] -> cosurg's tip pose ``T_base_tip`` (4, 4)."""
    T = np.array(T_wire, dtype=np.float64)
    T[:3, 3] += tip_offset_m * T[:3, 2]
    return T


def quat_from_matrix(R: FloatArray) -> tuple[float, float, float, float]:
    """Unit quaternion (qx, qy, qz, qw), qw >= 0, of a rotation matrix (3, 3)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(R, float).tolist()
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = ((m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = (0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s)
    n = math.sqrt(sum(c * c for c in q))
    sign = -1.0 if q[3] < 0.0 else 1.0
    qx, qy, qz, qw = (sign * c / n for c in q)
    return qx, qy, qz, qw


def matrix_from_quat(qx: float, qy: float, qz: float, qw: float) -> FloatArray:
    """Rotation matrix (3, 3) of a unit quaternion."""
    return np.array(
        [
            [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
            [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
            [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)],
        ]
    )


def pose_to_wire(T_base_tip: ArrayLike, tip_offset_m: float = TIP_OFFSET_M) -> FloatArray:
    """cosurg tip pose (4, 4) -> wire pose (7,) ``[x, y, z, qx, qy, qz, qw]`` [m]."""
    T = tip_to_wire(T_base_tip, tip_offset_m)
    out = np.empty(7)
    out[:3] = T[:3, 3]
    out[3:] = quat_from_matrix(T[:3, :3])
    return out


def pose_from_wire(v: ArrayLike, tip_offset_m: float = TIP_OFFSET_M) -> FloatArray:
    """Wire pose (7,) ``[x, y, z, qx, qy, qz, qw]`` -> cosurg tip pose ``T_base_tip`` (4, 4).

    Raises:
        RobotError: a non-finite value, or a quaternion whose norm is not 1
            (within :data:`QUAT_NORM_TOL`).
    """
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (7,) or not np.isfinite(a).all():
        raise RobotError(f"wire pose: expected 7 finite numbers, got {a.tolist()}")
    n = float(np.linalg.norm(a[3:]))
    if abs(n - 1.0) > QUAT_NORM_TOL:
        raise RobotError(f"wire pose: quaternion norm {n:.6g}, expected 1")
    T = np.eye(4)
    T[:3, :3] = matrix_from_quat(*(a[3:] / n).tolist())
    T[:3, 3] = a[:3]
    return wire_to_tip(T, tip_offset_m)


def twist_to_wire(
    twist_tip: ArrayLike, T_base_tip: ArrayLike, tip_offset_m: float = TIP_OFFSET_M
) -> FloatArray:
    """Tip twist (6,) ``[v; w]`` [m/s, rad/s] in the base frame -> the wire point's twist (6,).

    The wire point is ``tip_offset_m`` back along the tip's z: v_wire = v - w x r with
    r = p_tip - p_wire.
    """
    t = np.asarray(twist_tip, dtype=np.float64)
    r = tip_offset_m * np.asarray(T_base_tip, dtype=np.float64)[:3, 2]
    out = t.copy()
    out[:3] -= np.cross(t[3:], r)
    return out
