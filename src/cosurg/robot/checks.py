"""Conformance check of a robot backend, in the spirit of Gymnasium's ``check_env``.

:func:`check_robot` runs named sub-checks in order; each raises
:class:`~cosurg.errors.ConformanceError` (as ``check_input_device`` does) whose
message names the backend, the sub-check and the broken rule. The backend is
reset along the way and closed at the end. Every registered backend runs it in
the tests, the CRTK bridges included.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosurg.errors import ConformanceError, RobotError
from cosurg.robot.base import RobotBackend

FloatArray = NDArray[np.float64]

#: Tolerance of commanded joints against the limits [rad, rad, m, rad, rad, rad].
_TOL_Q = np.array([1e-6, 1e-6, 1e-7, 1e-6, 1e-6, 1e-6])
#: How far a physical backend's joints may overshoot a limit while braking.
_SLACK_Q = np.array([2e-3, 2e-3, 1e-4, 2e-3, 2e-3, 2e-3])


class _Check:
    """One sub-check's context: ``require`` raises a ConformanceError naming it."""

    def __init__(self, backend: RobotBackend, name: str, dt: float) -> None:
        self.backend, self.name, self.dt = backend, name, dt

    def require(self, ok: object, message: str) -> None:
        if not ok:
            raise ConformanceError(
                f"robot backend {type(self.backend).__name__}: {self.name}: {message}"
            )

    def close_to(self, a: ArrayLike, b: ArrayLike, atol: float, message: str) -> None:
        err = float(np.max(np.abs(np.asarray(a) - np.asarray(b))))
        self.require(err <= atol, f"{message} (max error {err:.3g} > {atol:.3g})")

    def raises_robot_error(self, call: Callable[[], object], message: str) -> None:
        try:
            call()
        except RobotError:
            return
        self.require(False, message)

    def settle(self, seconds: float) -> None:
        for _ in range(max(1, round(seconds / self.dt))):
            self.backend.step(self.dt)

    def within_limits(self, tag: str) -> None:
        b = self.backend
        lo, hi = b.kinematics.command_limits
        q = b.measured_js()
        self.require(
            np.all(q >= lo - _SLACK_Q) and np.all(q <= hi + _SLACK_Q),
            f"{tag}: joints {q.tolist()} outside limits",
        )
        for what, cmd in (("goal", b.goal_js()), ("setpoint", b.setpoint_js())):
            self.require(
                np.all(cmd >= lo - _TOL_Q) and np.all(cmd <= hi + _TOL_Q),
                f"{tag}: {what} {cmd.tolist()} outside limits",
            )


def check_state(c: _Check) -> None:
    """Shapes and dtypes of measured_js/measured_cp; measured_cp is the FK of measured_js."""
    b, kin = c.backend, c.backend.kinematics
    q = b.measured_js()
    c.require(q.shape == (6,) and q.dtype == np.float64, f"measured_js: {q.shape}, {q.dtype}")
    c.close_to(q, kin.q_home, 1e-6, "reset() goes home")
    T = b.measured_cp()
    c.require(T.shape == (4, 4) and T.dtype == np.float64, f"measured_cp: {T.shape}, {T.dtype}")
    c.close_to(T[3], [0.0, 0.0, 0.0, 1.0], 1e-12, "measured_cp's last row is 0 0 0 1")
    c.close_to(T[:3, :3].T @ T[:3, :3], np.eye(3), 1e-9, "measured_cp rotation is orthonormal")
    c.close_to(T, kin.forward(q), 1e-6, "measured_cp is the FK of measured_js")
    q[:] = 99.0
    c.require(np.all(b.measured_js() != 99.0), "measured_js returns a copy")


def check_step(c: _Check) -> None:
    """step(dt) advances ``time_s`` by dt and refuses dt <= 0, NaN and inf."""
    b, dt = c.backend, c.dt
    t0 = b.time_s
    b.step(dt)
    c.require(abs(b.time_s - t0 - dt) < 1e-9, "step(dt) advances time_s by dt")
    for bad in (0.0, -dt, float("nan"), float("inf")):
        c.raises_robot_error(partial(b.step, bad), f"step({bad}) must raise RobotError")


def check_servo_jp(c: _Check) -> None:
    """servo_jp to a reachable target converges, within the joint speed limits.

    Each step moves the setpoint by at most the speed limits x dt, except across a
    *hold*: a remote backend exposing ``holds`` (the CRTK bridges: no fresh
    ``measured_cp`` for 30 ms) sends nothing while it holds, then restarts its
    setpoint from the arm's, which moved meanwhile. A step during which it held
    (``holding`` before it, or ``holds`` grew) is not bounded; the next one is, from
    the restarted setpoint, so no commanded step exceeds the limit. The measured
    joints move by at most 1.25 x the speed limits x the time between samples: dt,
    or for a remote arm (``measured_stamp_s``) the difference of its own stamps,
    since its replies may lag a period and then catch up.
    """
    b, dt = c.backend, c.dt
    vmax = b.kinematics.speed_limits
    target = np.array([0.3, -0.2, 0.15, 0.5, 0.3, -0.4])
    res = b.servo_jp(target)
    c.require(not res.clamped and res.reason == "", f"reachable servo_jp reported {res}")
    # The setpoint obeys the limits exactly; a physical backend's joints may
    # overshoot the setpoint speed transiently while catching up (servo lag).
    prev, prev_sp = b.measured_js(), b.setpoint_js()
    prev_stamp = getattr(b, "measured_stamp_s", None)
    for _ in range(round(1.0 / dt)):
        holds = getattr(b, "holds", 0)
        was_holding = bool(getattr(b, "holding", False))
        b.step(dt)
        cur, sp = b.measured_js(), b.setpoint_js()
        if not was_holding and getattr(b, "holds", 0) == holds:
            c.require(
                np.all(np.abs(sp - prev_sp) <= vmax * dt * (1 + 1e-9) + 1e-12),
                f"speed limit exceeded by the setpoint: step {(sp - prev_sp).tolist()}",
            )
        stamp = getattr(b, "measured_stamp_s", None)
        elapsed = dt if stamp is None or prev_stamp is None else stamp - prev_stamp
        c.require(
            np.all(np.abs(cur - prev) <= vmax * elapsed * 1.25 + 1e-6),
            f"joints move much faster than the speed limits: step {(cur - prev).tolist()}"
            f" in {elapsed:.4f} s",
        )
        prev, prev_sp, prev_stamp = cur, sp, stamp
    c.settle(0.2)
    c.close_to(b.measured_js(), target, 1e-4, "servo_jp converges")
    c.within_limits("servo_jp")


def _reachable_goal(c: _Check) -> FloatArray:
    return c.backend.kinematics.forward(np.array([-0.2, 0.1, 0.12, -0.3, 0.2, 0.1]))


def check_servo_cp(c: _Check) -> None:
    """servo_cp to a reachable pose converges."""
    b = c.backend
    T_goal = _reachable_goal(c)
    res = b.servo_cp(T_goal)
    c.require(not res.clamped, f"reachable servo_cp reported {res}")
    c.settle(1.5)
    err = float(np.linalg.norm(b.measured_cp()[:3, 3] - T_goal[:3, 3]))
    c.require(err < 1e-4, f"servo_cp: tip {err * 1e3:.3f} mm from a reachable goal")


def check_adversarial(c: _Check) -> None:
    """NaN, far, on the RCM, inside the safe distance, beyond the limits: reported, held."""
    b = c.backend
    lo, hi = b.kinematics.command_limits
    T_goal = _reachable_goal(c)
    far = np.eye(4)
    far[:3, 3] = (1.0, -2.0, -3.0)
    on_rcm = T_goal.copy()
    on_rcm[:3, 3] = 0.0
    inside = T_goal.copy()
    inside[:3, 3] = 0.02 * T_goal[:3, 3] / np.linalg.norm(T_goal[:3, 3])
    above = T_goal.copy()
    above[2, 3] = 0.1
    skew = T_goal.copy()
    skew[:3, :3] *= 2.0
    poses = (
        ("NaN", np.full((4, 4), np.nan)),
        ("far", far),
        ("on RCM", on_rcm),
        ("inside safe distance", inside),
        ("above RCM", above),
        ("not a rotation", skew),
    )
    for tag, pose in poses:
        res = b.servo_cp(pose)
        c.require(res.clamped and res.reason, f"servo_cp({tag}) must report clamping")
        c.require(np.isfinite(res.q).all(), f"servo_cp({tag}) gave non-finite joints")
        c.settle(0.3)
        c.within_limits(f"servo_cp({tag})")
    for tag, qbad in (("NaN", np.full(6, np.nan)), ("beyond", hi + 1.0), ("below", lo - 1.0)):
        res = b.servo_jp(qbad)
        c.require(res.clamped and res.reason, f"servo_jp({tag}) must report clamping")
        c.settle(0.5)
        c.within_limits(f"servo_jp({tag})")
    c.raises_robot_error(
        lambda: b.servo_cp(np.eye(3)), "servo_cp of a (3, 3) array must raise RobotError"
    )


def check_move_cp(c: _Check) -> None:
    """move_cp interpolates (no jump in one step), finishes and ends at its goal."""
    b = c.backend
    b.reset()
    T_goal = b.kinematics.forward(np.array([0.1, 0.15, 0.11, 0.2, -0.1, 0.2]))
    res = b.move_cp(T_goal)
    c.require(not res.clamped, f"reachable move_cp reported {res}")
    c.require(b.is_moving, "move_cp starts a motion")
    b.step(c.dt)
    mid = float(np.linalg.norm(b.measured_cp()[:3, 3] - T_goal[:3, 3]))
    c.require(mid > 1e-3, "move_cp must not jump to the goal in one step")
    c.settle(3.0)
    c.require(not b.is_moving, "move_cp finishes")
    err = float(np.linalg.norm(b.measured_cp()[:3, 3] - T_goal[:3, 3]))
    c.require(err < 1e-4, f"move_cp: tip {err * 1e3:.3f} mm from its goal")


def check_jaw(c: _Check) -> None:
    """The jaw is clamped to its limits, ignores NaN and reaches its goal."""
    b = c.backend
    jlo, jhi = b.kinematics.jaw_limits
    c.require(b.jaw_servo_jp(10.0) == jhi, "jaw_servo_jp clamps to the jaw limit")
    c.require(b.jaw_servo_jp(float("nan")) == jhi, "jaw_servo_jp(NaN) keeps the goal")
    c.settle(1.0)
    jaw = b.jaw_measured_js()
    c.require(isinstance(jaw, float) and jlo - 1e-3 <= jaw <= jhi + 1e-3, f"jaw {jaw}")
    c.require(abs(jaw - jhi) < 1e-3, f"jaw reaches its goal, got {jaw}")


def check_close(c: _Check) -> None:
    """close() is idempotent; the backend refuses work afterwards."""
    b = c.backend
    b.close()
    b.close()
    c.require(b.closed, "closed is True after close()")
    for what, call in (
        ("measured_js", b.measured_js),
        ("measured_cp", b.measured_cp),
        ("step", lambda: b.step(c.dt)),
    ):
        c.raises_robot_error(call, f"{what}() of a closed backend must raise RobotError")


CHECKS: tuple[Callable[[_Check], None], ...] = (
    check_state,
    check_step,
    check_servo_jp,
    check_servo_cp,
    check_adversarial,
    check_move_cp,
    check_jaw,
    check_close,
)
"""The sub-checks, in the order :func:`check_robot` runs them."""


def check_robot(backend: RobotBackend, *, dt: float = 0.01) -> None:
    """Run every sub-check of :data:`CHECKS` on ``backend`` (reset first, closed at the end).

    Args:
        backend: the backend to check.
        dt: the step used throughout [s].

    Raises:
        ConformanceError: naming the backend, the sub-check and the broken rule.
    """
    backend.reset()
    for check in CHECKS:
        check(_Check(backend, check.__name__.removeprefix("check_"), dt))
