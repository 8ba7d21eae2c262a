"""Kinematics of the dVRK Classic PSM with the Large Needle Driver (metres, radians).

Modified (Craig) Denavit-Hartenberg parameters as published by the dVRK
(``sawIntuitiveResearchKit``: ``share/kinematic/psm.json`` for joints 1-3 and
``share/tool/LARGE_NEEDLE_DRIVER_400006.json`` for joints 4-6, the tool-tip
rotation and the jaw range). Each link ``i`` is

    T_{i-1,i} = Rx(alpha_i) Tx(a_i) Rz(theta_i) Tz(d_i),

with ``theta_i = q_i + offset_i`` (revolute) or ``d_i = q_i + offset_i``
(prismatic). The base frame is the remote centre of motion (RCM): at q = 0 the
shaft points along -z of the base. The tool tip is the jaw tip, 0.0102 m past
the wrist-yaw axis along the jaw, with the dVRK ``tooltip-offset`` rotation, so
at q = 0 the tip's z axis points along -z of the base (the ISI convention).

Limits (:attr:`PSMKinematics.joint_limits`) are the hardware ranges of the issue
table. Every command additionally keeps the end of the instrument shaft (the
origin of frame 4, where the wrist begins) at least ``safe_distance_m`` = 45 mm
from the RCM, as the dVRK does for Cartesian control
(``mtsIntuitiveResearchKit::PSM::SafeDistanceFromRCM``). With this DH table the
shaft end sits at ``q3 + offset_3 + d_4 = q3 - 0.0156`` m along the shaft, so the
safe distance is the lower insertion bound ``q3 >= 0.0606`` m
(:attr:`PSMKinematics.command_limits`). Older dVRK releases used ``q3 >= 40 mm``.

Speed limits are 90 deg/s on the outer yaw and pitch and 0.2 m/s on insertion
(the issue); for roll, wrist pitch, wrist yaw and the jaw we choose 360 deg/s,
a third of the dVRK's wrist trajectory-generator velocity (3 x 360 deg/s) and
fast enough to hold a fixed tool orientation while the outer joints move at
their own limit.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import ModuleType
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosurg._exports import lazy_module
from cosurg.errors import RobotError

FloatArray = NDArray[np.float64]

N_JOINTS = 6

# One row per joint: alpha [rad], a [m], d [m], offset [rad or m], prismatic.
_DH_ALPHA = np.array([np.pi / 2, -np.pi / 2, np.pi / 2, 0.0, -np.pi / 2, -np.pi / 2])
_DH_A = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0091])
_DH_D = np.array([0.0, 0.0, 0.0, 0.4162, 0.0, 0.0])
_DH_OFFSET = np.array([np.pi / 2, -np.pi / 2, -0.4318, 0.0, -np.pi / 2, -np.pi / 2])
_PRISMATIC = np.array([False, False, True, False, False, False])

_Q_LO = np.array([-1.588, -0.925, 0.0, -4.538, -1.396, -1.396])
_Q_HI = np.array([1.588, 0.925, 0.240, 4.538, 1.396, 1.396])
_QDOT_MAX = np.array([np.pi / 2, np.pi / 2, 0.2, 2 * np.pi, 2 * np.pi, 2 * np.pi])

#: R_6_tip: the dVRK ``tooltip-offset`` rotation (ISI convention).
R_6_TIP = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])
#: Default tip offset [m]: cosurg's tool tip is the jaw tip, this far along the tip's z
#: axis from the wrist-yaw axis. The dVRK's ``measured_cp`` uses 0 (the wrist-yaw axis
#: point); :mod:`cosurg.robot.crtk.convert` converts between the two.
JAW_TIP_M = 0.0102
JAW_LIMITS = (-0.698, 1.396)
JAW_SPEED_MAX = 2 * np.pi
SAFE_DISTANCE_M = 0.045

#: Joint names in dVRK order.
JOINT_NAMES = (
    "outer_yaw",
    "outer_pitch",
    "outer_insertion",
    "outer_roll",
    "outer_wrist_pitch",
    "outer_wrist_yaw",
)

# Largest entry of FK(q) - target [m or rad] for a solved pose to count as reached.
_POSE_TOL = 1e-7


class IKResult(NamedTuple):
    """A joint target as it will be sent, and whether it differs from what was asked.

    Attributes:
        q: (6,) joint positions [rad, rad, m, rad, rad, rad], always finite and
            within the command limits.
        clamped: True when ``q`` does not reach the requested target exactly
            (a limit was hit, the target was unreachable or invalid).
        reason: empty when not clamped, otherwise why (limits hit by name).
    """

    q: FloatArray
    clamped: bool
    reason: str


def _link_constants() -> FloatArray:
    """(6, 4, 4) constant parts Rx(alpha) Tx(a) of each link."""
    out = np.zeros((N_JOINTS, 4, 4))
    c, s = np.cos(_DH_ALPHA), np.sin(_DH_ALPHA)
    # Snap cos(pi/2) ~ 6e-17 to 0 so that q = 0 gives exact axis-aligned frames.
    c[np.abs(c) < 1e-15] = 0.0
    out[:, 0, 0] = 1.0
    out[:, 0, 3] = _DH_A
    out[:, 1, 1], out[:, 1, 2] = c, -s
    out[:, 2, 1], out[:, 2, 2] = s, c
    out[:, 3, 3] = 1.0
    return out


_A_LINKS = _link_constants()


def _t_6_tip(tip_offset_m: float) -> FloatArray:
    """(4, 4) T_6_tip: the ``tooltip-offset`` rotation, then ``tip_offset_m`` along its z."""
    t = np.eye(4)
    t[:3, :3] = R_6_TIP
    t[:3, 3] = R_6_TIP @ np.array([0.0, 0.0, tip_offset_m])
    return t


_T_6_TIP = _t_6_tip(JAW_TIP_M)


def frames(q: ArrayLike, tip_offset_m: float = JAW_TIP_M) -> FloatArray:
    """Frames of links 1..6 and of the tool tip in the base (RCM) frame.

    Args:
        q: (..., 6) joint positions [rad, rad, m, rad, rad, rad].
        tip_offset_m: distance of the tip from the wrist-yaw axis along the tip's z [m].

    Returns:
        (..., 7, 4, 4) homogeneous transforms T_base_i for i = 1..6, then T_base_tip.
    """
    q = np.asarray(q, dtype=np.float64)
    theta = np.where(_PRISMATIC, 0.0, q + _DH_OFFSET)
    d = np.where(_PRISMATIC, q + _DH_OFFSET, _DH_D)
    c, s = np.cos(theta), np.sin(theta)
    m = np.zeros((*q.shape, 4, 4))
    m[..., 0, 0], m[..., 0, 1] = c, -s
    m[..., 1, 0], m[..., 1, 1] = s, c
    m[..., 2, 2] = 1.0
    m[..., 2, 3] = d
    m[..., 3, 3] = 1.0
    links = _A_LINKS @ m  # (..., 6, 4, 4): T_{i-1,i}
    out = np.empty((*q.shape[:-1], N_JOINTS + 1, 4, 4))
    out[..., 0, :, :] = links[..., 0, :, :]
    for i in range(1, N_JOINTS):
        out[..., i, :, :] = out[..., i - 1, :, :] @ links[..., i, :, :]
    t_6_tip = _T_6_TIP if tip_offset_m == JAW_TIP_M else _t_6_tip(tip_offset_m)
    out[..., N_JOINTS, :, :] = out[..., N_JOINTS - 1, :, :] @ t_6_tip
    return out


def forward(q: ArrayLike, tip_offset_m: float = JAW_TIP_M) -> FloatArray:
    """Forward kinematics, batched.

    A single (6,) configuration takes the compiled closed form
    (:func:`cosurg.robot._kernels.fk`, the frame algebra of the IK); batches use the DH
    chain of :func:`frames`. Tests check the two agree.

    Args:
        q: (..., 6) joint positions.
        tip_offset_m: tip offset along the tip's z [m] (default the jaw tip).

    Returns:
        (..., 4, 4) T_base_tip [m].
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (N_JOINTS,):
        return frames(q, tip_offset_m)[..., N_JOINTS, :, :]
    out = np.empty((4, 4))
    kernels().fk(np.ascontiguousarray(q), float(tip_offset_m), out)
    return out


def jacobian(q: ArrayLike, tip_offset_m: float = JAW_TIP_M) -> FloatArray:
    """Geometric Jacobian of the tool tip in the base frame, batched.

    Args:
        q: (..., 6) joint positions.
        tip_offset_m: tip offset along the tip's z [m].

    Returns:
        (..., 6, 6) J with ``[v; omega] = J @ qdot``: rows 0-2 the tip's linear
        velocity [m/s], rows 3-5 its angular velocity [rad/s], both in the base frame.
    """
    f = frames(q, tip_offset_m)
    z = f[..., :N_JOINTS, :3, 2]  # joint axes z_i
    p = f[..., :N_JOINTS, :3, 3]  # axis origins
    p_tip = f[..., N_JOINTS, None, :3, 3]
    j = np.zeros((*f.shape[:-3], 6, N_JOINTS))
    rev = np.cross(z, p_tip - p)
    j[..., :3, :] = np.swapaxes(np.where(_PRISMATIC[:, None], z, rev), -1, -2)
    j[..., 3:, :] = np.swapaxes(np.where(_PRISMATIC[:, None], 0.0, z), -1, -2)
    return j


_D_SHAFT_END = float(_DH_OFFSET[2] + _DH_D[3])  # -0.0156 m: shaft end is at q3 + this
_A5 = float(_DH_A[5])


def _same_constants(module: ModuleType) -> None:
    assert module.D_SHAFT_END == _D_SHAFT_END and module.A5 == _A5


kernels = lazy_module("cosurg.robot._kernels", _same_constants)


def inverse_unclamped(
    T_base_tip: FloatArray, q4_ref: float = 0.0, tip_offset_m: float = JAW_TIP_M
) -> FloatArray | None:
    """Closed-form inverse kinematics through the RCM, without limits.

    The jaw tip and the tip orientation give the wrist-yaw axis point p6; the
    wrist-pitch point p5 (end of the shaft) is a5 = 9.1 mm back from p6 along
    the direction of p6 projected normal to the wrist-yaw axis. q1, q2 follow
    from the direction of p5 (the shaft passes through the RCM), q3 from its
    distance, and q4..q6 from the orientation of the wrist relative to frame 3.
    Solutions have cos(q2) > 0 and cos(q5) > 0, as the joint limits require.
    Compiled: :func:`cosurg.robot._kernels.ik`.

    Args:
        T_base_tip: (4, 4) finite target pose [m] with a proper rotation.
        q4_ref: roll [rad] whose nearest 2*pi turn is chosen (dVRK: "closest
            solution mod 2 pi"), kept within the roll limits.
        tip_offset_m: tip offset along the tip's z [m] that ``T_base_tip`` uses.

    Returns:
        (6,) joints, or None when the target is degenerate (on the RCM, or a
        wrist-yaw axis through the RCM).
    """
    out = np.empty(N_JOINTS)
    T = np.ascontiguousarray(T_base_tip, dtype=np.float64)
    ok = kernels().ik(T, float(q4_ref), float(tip_offset_m), _Q_LO[3], _Q_HI[3], out)
    return out if ok else None


@dataclass(frozen=True)
class PSMKinematics:
    """The Classic PSM with the Large Needle Driver: FK, Jacobian, closed-form IK, limits.

    Attributes:
        safe_distance_m: minimum distance from the RCM to the end of the shaft for
            every command (dVRK ``SafeDistanceFromRCM``, 45 mm).
        q_home: (6,) a reachable configuration, tool pointing down, 10 cm inserted.
        tip_offset_m: where the tool tip is, along the tip frame's z from the
            wrist-yaw axis [m]: the jaw tip, 10.2 mm (cosurg's convention, the
            default); 0 is the dVRK's ``measured_cp`` convention for this tool.
            The simulated backends use the default.
    """

    safe_distance_m: float = SAFE_DISTANCE_M
    q_home: tuple[float, ...] = (0.0, 0.0, 0.10, 0.0, 0.0, 0.0)
    tip_offset_m: float = JAW_TIP_M
    _cmd_lo: FloatArray = field(init=False, repr=False, compare=False)
    _home: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (0.0 <= self.safe_distance_m < _Q_HI[2] + _D_SHAFT_END):
            raise RobotError(
                f"safe_distance_m: expected in [0, {_Q_HI[2] + _D_SHAFT_END}) m,"
                f" got {self.safe_distance_m}"
            )
        if not (isinstance(self.tip_offset_m, int | float) and 0.0 <= self.tip_offset_m <= 0.05):
            raise RobotError(f"tip_offset_m: expected in [0, 0.05] m, got {self.tip_offset_m!r}")
        lo = _Q_LO.copy()
        lo[2] = max(lo[2], self.safe_distance_m - _D_SHAFT_END)
        object.__setattr__(self, "_cmd_lo", lo)
        q = np.array(self.q_home, float)
        if q.shape != (N_JOINTS,) or np.any(q < lo) or np.any(q > _Q_HI):
            raise RobotError(f"q_home: expected 6 joints within the command limits, got {q}")
        object.__setattr__(self, "_home", q)

    @property
    def joint_limits(self) -> tuple[FloatArray, FloatArray]:
        """(lower, upper), each (6,): hardware joint ranges [rad, rad, m, rad, rad, rad]."""
        return _Q_LO.copy(), _Q_HI.copy()

    @property
    def command_limits(self) -> tuple[FloatArray, FloatArray]:
        """(lower, upper): joint limits with the insertion raised to the safe distance."""
        return self._cmd_lo.copy(), _Q_HI.copy()

    @property
    def speed_limits(self) -> FloatArray:
        """(6,) joint speed limits [rad/s, rad/s, m/s, rad/s, rad/s, rad/s]."""
        return _QDOT_MAX.copy()

    @property
    def jaw_limits(self) -> tuple[float, float]:
        """(lower, upper) jaw opening [rad]."""
        return JAW_LIMITS

    def forward(self, q: ArrayLike) -> FloatArray:
        """T_base_tip (4, 4) [m] for joints q (6,), or (..., 4, 4) for (..., 6)."""
        return forward(_check_q(q), self.tip_offset_m)

    def jacobian(self, q: ArrayLike) -> FloatArray:
        """Geometric tip Jacobian (6, 6), rows [v; omega] in the base frame."""
        return jacobian(_check_q(q), self.tip_offset_m)

    def inverse(self, T_base_tip: ArrayLike, q_ref: ArrayLike | None = None) -> FloatArray:
        """Joints (6,) for a tip pose (4, 4), clamped to the command limits.

        Use :meth:`solve` to learn whether the target was reached.
        """
        return self.solve(T_base_tip, q_ref).q

    def solve(self, T_base_tip: ArrayLike, q_ref: ArrayLike | None = None) -> IKResult:
        """Closed-form IK with limits; says when the target cannot be reached.

        An unreachable target is clamped joint by joint to the command limits:
        in insertion this is exactly the nearest reachable point along the shaft,
        in the angles the nearest point in joint space. A non-finite or
        degenerate target (NaN, on the RCM, not a rotation) keeps ``q_ref``.

        Args:
            T_base_tip: (4, 4) target pose [m].
            q_ref: (6,) current joints (for the roll turn and as fallback);
                defaults to ``q_home``.

        Returns:
            IKResult with finite ``q`` within :attr:`command_limits`.
        """
        q_ref_arr = np.ascontiguousarray(self.q_home if q_ref is None else q_ref, dtype=np.float64)
        if q_ref_arr.shape != (N_JOINTS,):
            raise RobotError(f"q_ref: expected shape (6,), got {q_ref_arr.shape}")
        T = np.ascontiguousarray(T_base_tip, dtype=np.float64)
        if T.shape != (4, 4):
            raise RobotError(f"T_base_tip: expected a (4, 4) pose, got shape {T.shape}")
        out, q = np.empty(N_JOINTS), np.empty(N_JOINTS)
        code, hit = kernels().solve(
            T,
            q_ref_arr,
            self._home,
            self._cmd_lo,
            _Q_HI,
            float(self.tip_offset_m),
            out,
            q,
            np.empty((4, 4)),
        )
        return self._result(out, q, code, hit)

    def clamp(self, q: ArrayLike, T_target: FloatArray | None = None) -> IKResult:
        """Clamp joints (6,) to the command limits and report which limits were hit.

        Args:
            q: (6,) finite joints.
            T_target: (4, 4) pose the joints were solved for; when given, the
                result is also marked clamped if FK(q) misses it.
        """
        qa = np.ascontiguousarray(q, dtype=np.float64)
        work = np.empty((4, 4))
        T = work if T_target is None else np.ascontiguousarray(T_target, dtype=np.float64)
        out = np.empty(N_JOINTS)
        code, hit = kernels().clamp(
            qa, self._cmd_lo, _Q_HI, T, T_target is not None, float(self.tip_offset_m), out, work
        )
        return self._result(out, qa, code, hit)

    def _result(self, q: FloatArray, q_solved: FloatArray, code: int, hit: int) -> IKResult:
        """IKResult of a kernel's (code, hit) for joints ``q`` solved as ``q_solved``."""
        if code == 0:
            return IKResult(q, False, "")
        if code == 4:  # LIMITS
            names = ", ".join(JOINT_NAMES[i] for i in range(N_JOINTS) if hit >> i & 1)
            if q_solved[2] < self._cmd_lo[2]:
                names += f" (insertion below the {self.safe_distance_m * 1e3:g} mm safe distance)"
            return IKResult(q, True, f"joint limits: {names}")
        return IKResult(q, True, _REASONS[code])


_REASONS = {
    1: "non-finite target: kept current joints",
    2: "target rotation is not a rotation: kept current",
    3: "degenerate target (on the RCM): kept current",
    5: "pose not reachable with the wrist solution in limits",
}


def _check_q(q: ArrayLike) -> FloatArray:
    arr = np.asarray(q, dtype=np.float64)
    if arr.shape[-1:] != (N_JOINTS,):
        raise RobotError(f"q: expected shape (..., 6), got {arr.shape}")
    return arr
