"""Every registered backend passes check_robot; both follow the same path."""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest

from cosurg.errors import ConformanceError, RobotError
from cosurg.robot import PSMKinematics, check_robot, make_robot
from cosurg.robot.base import rate_limit
from cosurg.robot.checks import CHECKS
from cosurg.robot.kinematic import KinematicPSM
from cosurg.robot.registry import SIMULATED_ROBOTS

KIN = PSMKinematics()


@pytest.mark.parametrize("name", SIMULATED_ROBOTS)
def test_check_robot(name):
    check_robot(make_robot(name))


def test_unknown_backend_raises():
    with pytest.raises(RobotError, match="unknown robot backend 'nope'"):
        make_robot("nope")


def test_import_does_not_import_mujoco():
    code = "import sys, cosurg.robot; print('mujoco' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_rate_limit_scales_uniformly():
    q = rate_limit(np.zeros(2), np.array([2.0, 1.0]), np.array([0.5, 0.5]))
    np.testing.assert_allclose(q, [0.5, 0.25])  # limited by joint 0; direction kept
    np.testing.assert_allclose(
        rate_limit(np.zeros(2), np.array([0.1, 0.2]), np.ones(2)), [0.1, 0.2]
    )


def _circle_path(n: int, radius_m: float = 0.015) -> np.ndarray:
    """A 30 mm circle 11 cm below the RCM, tool pointing down, sampled every 10 ms."""
    home = KIN.forward(np.array([0.0, 0.0, 0.11, 0.0, 0.0, 0.0]))
    t = np.linspace(0.0, 2 * np.pi, n)
    poses = np.repeat(home[None], n, axis=0)
    poses[:, 0, 3] += radius_m * (1 - np.cos(t))  # starts at home
    poses[:, 1, 3] += radius_m * np.sin(t)
    return poses


@pytest.mark.parametrize("name", SIMULATED_ROBOTS)
def test_backends_follow_the_commanded_path(name):
    poses = _circle_path(300)  # 3 s at 10 ms: about 31 mm/s
    robot = make_robot(name, q0=KIN.inverse(poses[0]))
    err = np.empty(len(poses))
    for i, T in enumerate(poses):
        assert not robot.servo_cp(T).clamped
        robot.step(0.01)
        err[i] = np.linalg.norm(robot.measured_cp()[:3, 3] - T[:3, 3])
    robot.close()
    assert err.max() < 0.5e-3, f"{name}: max tracking error {err.max() * 1e3:.3f} mm"


def test_backends_agree_with_each_other():
    poses = _circle_path(200)
    robots = [make_robot(n, q0=KIN.inverse(poses[0])) for n in SIMULATED_ROBOTS]
    tips = np.empty((len(robots), len(poses), 3))
    for i, T in enumerate(poses):
        for k, robot in enumerate(robots):
            robot.servo_cp(T)
            robot.step(0.01)
            tips[k, i] = robot.measured_cp()[:3, 3]
    gap = np.linalg.norm(tips - tips[:1], axis=-1).max()
    assert gap < 0.5e-3, f"backends differ by {gap * 1e3:.3f} mm"


def test_kinematic_speed_limits_exact():
    robot = make_robot("kinematic")
    robot.servo_jp(np.array([1.0, 0.5, 0.2, 1.0, 1.0, 1.0]))
    q0 = robot.measured_js()
    robot.step(0.01)
    step = np.abs(robot.measured_js() - q0)
    assert np.max(step / (KIN.speed_limits * 0.01)) == pytest.approx(1.0)


def test_mujoco_step_semantics_and_render():
    robot = make_robot("mujoco")
    assert robot.timestep_s <= 1e-3
    robot.step(0.01)
    assert robot.data.time == pytest.approx(0.01)  # round(dt / timestep) physics steps
    with pytest.raises(RobotError, match="shorter than the physics step"):
        robot.step(1e-4)
    try:
        img = robot.render(64, 48)
    except RobotError as err:
        assert "no offscreen OpenGL renderer" in str(err)
    else:
        assert img.shape == (48, 64, 3) and img.dtype == np.uint8 and img.any()
    robot.close()


class _NoGuardStep(KinematicPSM):
    """A broken backend: step() accepts dt <= 0 (it should raise RobotError)."""

    def step(self, dt: float) -> None:
        if dt > 0:
            super().step(dt)


class _LeakyState(KinematicPSM):
    """A broken backend: measured_js() hands out its internal array."""

    def measured_js(self):
        self._leak = getattr(self, "_leak", super().measured_js())
        return self._leak


@pytest.mark.parametrize(
    ("backend", "sub_check"),
    [
        (_NoGuardStep, "step: step(0.0) must raise RobotError"),
        (_LeakyState, "state: measured_js returns a copy"),
    ],
)
def test_check_robot_names_the_broken_sub_check(backend, sub_check):
    with pytest.raises(ConformanceError, match=rf"{backend.__name__}: {re.escape(sub_check)}"):
        check_robot(backend())


class _Resyncs(KinematicPSM):
    """Like a CRTK bridge: ``jump_at`` steps into its first servo_jp, its setpoint restarts
    0.1 rad away, where the arm went meanwhile (its ``measured_stamp_s`` then says the
    time that took, unless ``stamped`` is False). With ``hold_at``, it exposes ``holds``
    and counts a hold (silence) at that step; without, it has no ``holds`` at all."""

    def __init__(self, jump_at: int = 10, hold_at: int | None = None, stamped: bool = True):
        super().__init__()
        if hold_at is not None:
            self.holds, self.holding = 0, False
        self._jump_at, self._hold_at, self._stamped, self._n = jump_at, hold_at, stamped, -1
        self._held_s = 0.0

    @property
    def measured_stamp_s(self) -> float:
        return self.time_s + self._held_s

    def servo_jp(self, q):
        self._n = max(self._n, 0)
        return super().servo_jp(q)

    def _advance(self, dt: float) -> float:
        if self._n < 0:
            return super()._advance(dt)
        self._n += 1
        if self._n == self._hold_at:
            self.holds += 1
        if self._n == self._jump_at:
            self._setpoint[0] += 0.1  # 0.1 rad in one step: > 5x the limit x dt
            self._held_s += 2 * 0.1 / self.kinematics.speed_limits[0] if self._stamped else 0.0
            return dt
        return super()._advance(dt)


def test_check_servo_jp_allows_a_setpoint_restart_only_across_a_hold():
    assert 0.1 > 5 * PSMKinematics().speed_limits[0] * 0.01
    check_robot(_Resyncs(jump_at=10, hold_at=10))  # the restart is the hold's: passes
    setpoint = r"_Resyncs: servo_jp: speed limit exceeded by the setpoint: step \[0\.1"
    with pytest.raises(ConformanceError, match=setpoint):  # no holds attribute (kinematic-like)
        check_robot(_Resyncs(jump_at=10))
    with pytest.raises(ConformanceError, match=setpoint):  # a jump after the hold ended
        check_robot(_Resyncs(jump_at=12, hold_at=10))
    joints = r"_Resyncs: servo_jp: joints move much faster than the speed limits: step \[0\.1"
    with pytest.raises(ConformanceError, match=joints):  # the arm's own stamps say 10 ms
        check_robot(_Resyncs(jump_at=10, hold_at=10, stamped=False))
    check_robot(KinematicPSM())  # unaffected


def test_sub_checks_run_in_order():
    assert [c.__name__ for c in CHECKS] == [
        "check_state",
        "check_step",
        "check_servo_jp",
        "check_servo_cp",
        "check_adversarial",
        "check_move_cp",
        "check_jaw",
        "check_close",
    ]
