"""The robot interface (CRTK names, as on the dVRK); its conformance check is in ``checks``.

Every backend is a :class:`RobotBackend`: the same limits, rate limiting and
Cartesian interpolation live here, a backend only says how its joints follow
the rate-limited setpoint over time (``_advance``) and where they are
(``_read_q``). Units are metres and radians; poses are (4, 4) ``T_base_tip``
with the base frame at the RCM.

Command path: ``servo_jp``/``servo_cp``/``move_cp`` produce a *goal* within the
command limits (every clamp is reported in the returned :class:`IKResult`);
``step(dt)`` moves the *setpoint* toward the goal at no more than the joint
speed limits (the whole joint step is scaled uniformly, so the direction of
motion in joint space is kept) and lets the backend follow it.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosurg.errors import RobotError
from cosurg.robot.psm import N_JOINTS, IKResult, PSMKinematics, forward, kernels

FloatArray = NDArray[np.float64]

#: Default Cartesian speeds of ``move_cp`` [m/s] and [rad/s].
MOVE_LINEAR_SPEED = 0.05
MOVE_ANGULAR_SPEED = 1.0


def rate_limit(q_from: FloatArray, q_to: FloatArray, max_step: FloatArray) -> FloatArray:
    """Step from ``q_from`` toward ``q_to`` with |step_i| <= max_step_i for every joint.

    The step is scaled uniformly, so the joint-space direction is kept.

    Args:
        q_from, q_to: (n,) joints.
        max_step: (n,) largest allowed step per joint (speed limit x dt).

    Returns:
        (n,) new joints.
    """
    out = np.empty(q_from.shape)
    args = (q_from, q_to, max_step)
    kernels().rate_limit(*(np.ascontiguousarray(a, dtype=np.float64) for a in args), out)
    return out


def _log_so3(R: FloatArray) -> FloatArray:
    """Rotation vector (3,) [rad] of a rotation matrix (3, 3)."""
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = 0.5 * float(np.linalg.norm(w))
    c = 0.5 * (float(np.trace(R)) - 1.0)
    angle = math.atan2(s, c)
    if angle < 1e-12:
        return 0.5 * w
    if angle > math.pi - 1e-6:
        # Near pi the skew part vanishes; R + I has the axis in each column.
        m = R + np.eye(3)
        axis = m[:, int(np.argmax(np.linalg.norm(m, axis=0)))]
        return angle * axis / np.linalg.norm(axis)
    return angle / (2.0 * s) * w


def _exp_so3(w: FloatArray) -> FloatArray:
    """Rotation matrix (3, 3) of a rotation vector (3,) [rad] (Rodrigues)."""
    angle = float(np.linalg.norm(w))
    k = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if angle < 1e-12:
        return np.eye(3) + k
    return np.eye(3) + math.sin(angle) / angle * k + (1.0 - math.cos(angle)) / angle**2 * (k @ k)


class RobotBackend(ABC):
    """A simulated dVRK PSM behind the CRTK command names.

    Args:
        kinematics: the arm model (limits, FK/IK); default Classic PSM + LND.
        q0: (6,) initial joints, default ``kinematics.q_home``.
    """

    #: Registry name of the backend.
    name: str = ""

    def __init__(
        self, kinematics: PSMKinematics | None = None, q0: ArrayLike | None = None
    ) -> None:
        self.kinematics = kinematics if kinematics is not None else PSMKinematics()
        self._lo, self._hi = self.kinematics.command_limits
        self._qdot_max = self.kinematics.speed_limits
        self._jaw_lo, self._jaw_hi = self.kinematics.jaw_limits
        self._jaw_speed = 2.0 * math.pi
        q = self._initial_q(q0)
        self._goal = q.copy()  # latest commanded joints, within limits
        self._setpoint = q.copy()  # rate-limited reference the joints follow
        self._jaw_goal = 0.0
        self._jaw_setpoint = 0.0
        self._time_s = 0.0
        self._closed = False
        # Active move_cp: start/end pose, elapsed and total time.
        self._move: tuple[FloatArray, FloatArray, FloatArray, float] | None = None
        self._move_elapsed = 0.0

    def _initial_q(self, q0: ArrayLike | None) -> FloatArray:
        q = np.asarray(self.kinematics.q_home if q0 is None else q0, dtype=np.float64)
        if q.shape != (N_JOINTS,) or not np.isfinite(q).all():
            raise RobotError(f"q0: expected 6 finite joints, got {q0!r}")
        if np.any(q < self._lo) or np.any(q > self._hi):
            raise RobotError(
                f"q0: {q.tolist()} is outside the command limits "
                f"{self._lo.tolist()} .. {self._hi.tolist()}"
            )
        return q

    # -- what a backend implements ------------------------------------------------

    @abstractmethod
    def _advance(self, dt: float) -> float:
        """Advance the simulation by about ``dt`` s, following the setpoint.

        Must call :meth:`_update_setpoint` with the time of each sub-step.

        Returns:
            The time actually advanced [s].
        """

    @abstractmethod
    def _read_q(self) -> FloatArray:
        """(6,) current joints (not copied)."""

    @abstractmethod
    def _read_jaw(self) -> float:
        """Current jaw angle [rad]."""

    @abstractmethod
    def _teleport(self, q: FloatArray, jaw: float) -> None:
        """Put the joints at ``q`` (and the jaw at ``jaw``) at rest."""

    def _close(self) -> None:  # noqa: B027 - optional hook
        """Release resources (once)."""

    # -- CRTK ---------------------------------------------------------------------

    def measured_js(self) -> FloatArray:
        """(6,) measured joint positions [rad, rad, m, rad, rad, rad]."""
        self._check_open()
        return self._read_q().copy()

    def measured_cp(self) -> FloatArray:
        """(4, 4) measured tip pose T_base_tip [m]."""
        self._check_open()
        return forward(self._read_q())

    def setpoint_js(self) -> FloatArray:
        """(6,) rate-limited joint setpoint the backend is following."""
        self._check_open()
        return self._setpoint.copy()

    def goal_js(self) -> FloatArray:
        """(6,) latest commanded joints after limits (where the setpoint is going)."""
        self._check_open()
        return self._goal.copy()

    def jaw_measured_js(self) -> float:
        """Measured jaw angle [rad]."""
        self._check_open()
        return self._read_jaw()

    def servo_jp(self, q: ArrayLike) -> IKResult:
        """Command joint positions; out-of-limit values are clamped and reported.

        A non-finite command keeps the previous goal.
        """
        self._check_open()
        arr = np.asarray(q, dtype=np.float64)
        if arr.shape != (N_JOINTS,):
            raise RobotError(f"servo_jp: expected 6 joints, got shape {arr.shape}")
        self._move = None
        if not np.isfinite(arr).all():
            return IKResult(self._goal.copy(), True, "non-finite command: kept current goal")
        result = self.kinematics.clamp(arr)
        self._goal[:] = result.q
        return result

    def servo_cp(self, pose: ArrayLike) -> IKResult:
        """Command a tip pose (4, 4) [m]; unreachable poses are clamped and reported."""
        self._check_open()
        self._move = None
        result = self.kinematics.solve(pose, self._goal)
        self._goal[:] = result.q
        return result

    def move_cp(self, pose: ArrayLike, duration_s: float | None = None) -> IKResult:
        """Move to a tip pose along a straight line (slerp in orientation) over time.

        The motion runs over the following :meth:`step` calls, at
        ``MOVE_LINEAR_SPEED``/``MOVE_ANGULAR_SPEED`` unless ``duration_s`` is
        given, with a smooth (cosine) time profile; joint speed limits still
        apply on top. An unreachable pose is replaced by the clamped one (reported).
        """
        self._check_open()
        result = self.kinematics.solve(pose, self._goal)
        start = forward(self._setpoint)
        end = forward(result.q)
        rotvec = _log_so3(start[:3, :3].T @ end[:3, :3])
        if duration_s is None:
            duration_s = max(
                float(np.linalg.norm(end[:3, 3] - start[:3, 3])) / MOVE_LINEAR_SPEED,
                float(np.linalg.norm(rotvec)) / MOVE_ANGULAR_SPEED,
            )
        elif not (math.isfinite(duration_s) and duration_s >= 0.0):
            raise RobotError(f"move_cp: duration_s must be finite and >= 0, got {duration_s}")
        self._move = (start, end, rotvec, float(duration_s))
        self._move_elapsed = 0.0
        return result

    @property
    def is_moving(self) -> bool:
        """True while a :meth:`move_cp` is being executed."""
        return self._move is not None

    def jaw_servo_jp(self, angle: float) -> float:
        """Command the jaw opening [rad]; returns the angle sent, clamped to the jaw limits.

        A non-finite angle keeps the previous jaw goal.
        """
        self._check_open()
        a = float(angle)
        if math.isfinite(a):
            self._jaw_goal = min(max(a, self._jaw_lo), self._jaw_hi)
        return self._jaw_goal

    def step(self, dt: float) -> None:
        """Advance the simulation by ``dt`` seconds (> 0)."""
        self._check_open()
        dt = float(dt)
        if not (math.isfinite(dt) and dt > 0.0):
            raise RobotError(f"step: dt must be a finite number of seconds > 0, got {dt}")
        if self._move is not None:
            self._advance_move(dt)
        self._time_s += self._advance(dt)

    def reset(self, q: ArrayLike | None = None) -> None:
        """Put the arm at rest at ``q`` (default home) at once; cancels any motion."""
        self._check_open()
        qa = self._initial_q(q)
        self._goal[:] = qa
        self._setpoint[:] = qa
        self._jaw_goal = self._jaw_setpoint = 0.0
        self._move = None
        self._teleport(qa, 0.0)

    def close(self) -> None:
        """Release the backend; later calls raise :class:`RobotError`. Idempotent."""
        if not self._closed:
            self._closed = True
            self._close()

    @property
    def time_s(self) -> float:
        """Simulated time since creation [s]."""
        return self._time_s

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._closed

    def __enter__(self) -> RobotBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- shared machinery ---------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise RobotError(f"robot backend {self.name!r} is closed")

    def _update_setpoint(self, dt: float) -> FloatArray:
        """Move the setpoint toward the goal by at most the speed limits x ``dt``.

        Returns:
            (6,) setpoint velocity over this sub-step [rad/s, m/s].
        """
        new = rate_limit(self._setpoint, self._goal, self._qdot_max * dt)
        vel = (new - self._setpoint) / dt
        self._setpoint[:] = new
        jaw_step = self._jaw_speed * dt
        self._jaw_setpoint += min(max(self._jaw_goal - self._jaw_setpoint, -jaw_step), jaw_step)
        return vel

    def _advance_move(self, dt: float) -> None:
        assert self._move is not None
        start, end, rotvec, duration = self._move
        self._move_elapsed += dt
        if self._move_elapsed >= duration:
            s = 1.0
            self._move = None
        else:
            s = 0.5 - 0.5 * math.cos(math.pi * self._move_elapsed / duration)
        pose = np.eye(4)
        pose[:3, :3] = start[:3, :3] @ _exp_so3(s * rotvec)
        pose[:3, 3] = (1.0 - s) * start[:3, 3] + s * end[:3, 3]
        self._goal[:] = self.kinematics.solve(pose, self._goal).q
