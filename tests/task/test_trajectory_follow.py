"""The trial loop: success in every mode, direct teleoperation, the disturbance, records."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cosurg.errors import ConfigError, DataError
from cosurg.operators import InputDevice, SimulatedParticipant, sample_participants
from cosurg.planning import smooth_path
from cosurg.robot import make_robot
from cosurg.robot.kinematic import KinematicPSM
from cosurg.task import trajectory_follow as tf
from cosurg.task.config import TaskConfig
from cosurg.task.trajectory_follow import (
    TrajectoryFollowTask,
    TrialRecord,
    TrialSpec,
    disturbance_vector,
    run_trial,
    run_trial_on,
    trial_seeds,
)

U = np.linspace(0.0, 1.0, 81)
# A smooth 73 mm curve inside the default box: long enough that every mode is
# still on its way at the disturbance (t = 3 s) with a 10 mm/s operator.
REFERENCE = np.stack([15.0 + 55.0 * U, 30.0 + 20.0 * np.sin(np.pi * U), 15.0 + 15.0 * U], axis=1)
PLANNED = smooth_path(REFERENCE)
CONFIG = TaskConfig(time_limit_s=15.0)


class ConstantSpeedOperator:
    """Moves a set point along the reference at constant speed (an InputDevice).

    ``gain`` = 0: the hand *is* the set point (open loop). ``gain`` > 0: the hand
    also corrects the tool's error, ``hand += gain * (set point - tool)`` per tick
    (with gain 1 and alpha = 0, the tool lands on the set point one tick later).
    """

    def __init__(self, speed_mm_s: float = 10.0, gain: float = 1.0) -> None:
        self.speed_mm_s, self.gain = speed_mm_s, gain
        self.seeds: list[int | None] = []

    def reset(self, reference_mm, start_mm, target_mm, period_s, seed=None):
        self.ref = np.asarray(reference_mm, dtype=np.float64)
        self.s = np.concatenate(
            [[0.0], np.cumsum(np.linalg.norm(np.diff(self.ref, axis=0), axis=1))]
        )
        self.hand = np.array(start_mm, dtype=np.float64)
        self.seeds.append(seed)
        return self.hand.copy()

    def setpoint(self, t_s: float) -> np.ndarray:
        s = min(self.speed_mm_s * t_s, self.s[-1])
        return np.array([np.interp(s, self.s, self.ref[:, i]) for i in range(3)])

    def read(self, t_s, tool_mm):
        p = self.setpoint(t_s)
        if self.gain == 0.0:
            self.hand = p
        else:
            self.hand = self.hand + self.gain * (p - np.asarray(tool_mm))
        return self.hand.copy()

    def close(self):
        pass


def _spec(mode: str, disturbance: bool = False, seed: int = 7, **kw) -> TrialSpec:
    return TrialSpec(REFERENCE, PLANNED, mode, disturbance, seed, **kw)


def test_operator_is_an_input_device():
    assert isinstance(ConstantSpeedOperator(), InputDevice)


@pytest.mark.parametrize("mode", ["none", "simple", "auto"])
@pytest.mark.parametrize("disturbance", [False, True])
def test_every_mode_reaches_the_target(mode, disturbance):
    rec = run_trial(_spec(mode, disturbance), ConstantSpeedOperator(), CONFIG)
    assert rec.success
    assert math.isfinite(rec.completion_time_s)
    assert rec.completion_time_s == pytest.approx(rec.n_ticks * CONFIG.period_s)
    assert np.linalg.norm(rec.measured[-1] - REFERENCE[-1]) <= CONFIG.target_radius_mm
    # Not already there one tick earlier.
    assert np.linalg.norm(rec.measured[-2] - REFERENCE[-1]) > CONFIG.target_radius_mm
    # It takes about path length / speed (71.6 mm at 10 mm/s), not far longer.
    assert 6.0 < rec.completion_time_s < 9.0


def test_record_shapes_and_dtypes():
    rec = run_trial(_spec("auto", True), ConstantSpeedOperator(), CONFIG)
    n, m = rec.n_ticks, CONFIG.shared.horizon
    shapes = {
        "t": (n,),
        "hand": (n, 3),
        "predicted": (n, m, 3),
        "u_a": (n, 3),
        "alpha": (n,),
        "rule": (n,),
        "commanded": (n, 3),
        "measured": (n, 3),
        "q": (n, 6),
        "ik_clamped": (n,),
        "disturbance_vector_mm": (3,),
    }
    for name, shape in shapes.items():
        a = getattr(rec, name)
        assert a.shape == shape, name
        assert not a.flags.writeable, name
        assert np.all(np.isfinite(a)), name
    assert rec.rule.dtype == np.int8 and set(np.unique(rec.rule)) <= {0, 1, 2}
    assert rec.ik_clamped.dtype == np.bool_ and not rec.ik_clamped.any()
    np.testing.assert_allclose(rec.t, np.arange(n) * CONFIG.period_s, rtol=0, atol=1e-12)
    assert np.all((rec.alpha >= 0.0) & (rec.alpha <= 1.0))
    assert np.linalg.norm(rec.disturbance_vector_mm) == pytest.approx(10.0, abs=1e-12)
    # The tool is the FK of the recorded joints, mapped back to the task frame.
    frame = CONFIG.task_frame()
    kin = make_robot("kinematic").kinematics
    np.testing.assert_allclose(
        frame.to_task_mm(kin.forward(rec.q)[:, :3, 3]), rec.measured, atol=1e-9
    )


def test_modes_record_their_alpha_and_rules():
    none = run_trial(_spec("none"), ConstantSpeedOperator(), CONFIG)
    simple = run_trial(_spec("simple"), ConstantSpeedOperator(), CONFIG)
    assert np.all(none.alpha == 0.0) and np.all(none.rule == -1)
    assert np.all(simple.alpha == 0.5) and np.all(simple.rule == -1)


def test_direct_teleoperation_tool_follows_hand():
    """alpha = 0: every hand displacement reaches the tool unchanged (eq. 9)."""
    rec = run_trial(_spec("none"), ConstantSpeedOperator(), CONFIG)
    # The hand starts at the start, so commanded = hand exactly, and the kinematic
    # robot tracks the command (well within its speed limits) to rounding.
    np.testing.assert_allclose(rec.commanded, rec.hand, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rec.measured, rec.commanded, rtol=0, atol=1e-9)


def test_direct_teleoperation_disturbance_is_rate_limited_then_followed():
    rec = run_trial(_spec("none", True), ConstantSpeedOperator(gain=0.0), CONFIG)
    k = _disturbance_tick(CONFIG)
    gap = np.linalg.norm(rec.hand - rec.commanded, axis=1)
    np.testing.assert_allclose(gap[:k], 0.0, atol=1e-9)
    # The 10 mm step is carried at most 1 mm per tick (100 mm/s x 10 ms) ...
    step = np.linalg.norm(np.diff(rec.commanded, axis=0), axis=1)
    assert step.max() <= 1.0 + 1e-12
    np.testing.assert_allclose(step[k - 1 : k + 8], 1.0, atol=1e-12)
    assert gap[k] == pytest.approx(9.0, abs=0.1)
    assert np.all(np.diff(gap[k : k + 10]) < 0.0)
    # ... and then the tool follows the hand exactly again.
    np.testing.assert_allclose(gap[k + 10 :], 0.0, atol=1e-9)
    np.testing.assert_allclose(rec.measured, rec.commanded, rtol=0, atol=1e-9)


def _disturbance_tick(config: TaskConfig) -> int:
    return round(config.disturbance_t_s / config.period_s)


def test_disturbance_passes_through_blend_exactly():
    """Without the rate limit, the step reaches the command as (1 - alpha) d in one tick."""
    cfg = dataclasses.replace(CONFIG, shared=dataclasses.replace(CONFIG.shared, max_speed_mm_s=1e6))
    op = ConstantSpeedOperator(gain=0.0)
    calm = run_trial(_spec("simple", False), op, cfg)
    hit = run_trial(_spec("simple", True), op, cfg)
    k = _disturbance_tick(cfg)
    assert hit.t[k] == pytest.approx(3.0)
    d = hit.disturbance_vector_mm
    np.testing.assert_array_equal(hit.commanded[:k], calm.commanded[:k])
    np.testing.assert_array_equal(hit.hand[:k], calm.hand[:k])
    np.testing.assert_allclose(hit.hand[k] - calm.hand[k], d, atol=1e-12)
    np.testing.assert_allclose(hit.commanded[k] - calm.commanded[k], 0.5 * d, atol=1e-9)


def test_disturbance_knocks_tool_off_by_one_minus_alpha():
    """Default rate limit: the tool is displaced by ~10 (1 - 0.5) = 5 mm within ~50 ms of 3 s."""
    op = ConstantSpeedOperator(gain=0.0)
    calm = run_trial(_spec("simple", False), op, CONFIG)
    hit = run_trial(_spec("simple", True), op, CONFIG)
    k = _disturbance_tick(CONFIG)
    np.testing.assert_array_equal(hit.measured[:k], calm.measured[:k])
    diff = hit.measured[k : k + 20] - calm.measured[k : k + 20]
    norms = np.linalg.norm(diff, axis=1)
    # 1 mm per tick: 5 ticks to carry 5 mm, while the autonomy (0.125 mm per tick at
    # alpha = 0.5) pulls both runs towards the path.
    assert 4.0 < norms.max() <= 5.0 + 1e-9
    assert norms[0] == pytest.approx(1.0, abs=0.2)
    d = hit.disturbance_vector_mm
    j = int(norms.argmax())
    assert j <= 6
    assert diff[j] @ d / (norms[j] * 10.0) > 0.95
    # The distance to the path grows by about that much.
    assert hit.success


def test_determinism_and_seeds():
    a = run_trial(_spec("auto", True, seed=11), ConstantSpeedOperator(), CONFIG)
    b = run_trial(_spec("auto", True, seed=11), ConstantSpeedOperator(), CONFIG)
    c = run_trial(_spec("auto", True, seed=12), ConstantSpeedOperator(), CONFIG)
    for f in dataclasses.fields(TrialRecord):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(va, np.ndarray):
            np.testing.assert_array_equal(va, vb, err_msg=f.name)
        elif isinstance(va, float) and math.isnan(va):
            assert math.isnan(vb)
        else:
            assert va == vb, f.name
    assert not np.array_equal(a.disturbance_vector_mm, c.disturbance_vector_mm)
    # The disturbance comes from the seed alone, as documented.
    rng, dev_seed = trial_seeds(11)
    np.testing.assert_array_equal(a.disturbance_vector_mm, disturbance_vector(rng, 10.0))
    assert a.device_seed == dev_seed
    op = ConstantSpeedOperator()
    rec = run_trial(_spec("none", seed=11, device_seed=5), op, CONFIG)
    assert op.seeds == [5] and rec.device_seed == 5
    np.testing.assert_array_equal(
        run_trial(_spec("none"), ConstantSpeedOperator(), CONFIG).disturbance_vector_mm, np.zeros(3)
    )


def test_robot_is_reused_and_left_open():
    robot = make_robot("kinematic")
    first = run_trial(_spec("auto", True), ConstantSpeedOperator(), CONFIG, robot=robot)
    again = run_trial(_spec("auto", True), ConstantSpeedOperator(), CONFIG, robot=robot)
    fresh = run_trial(_spec("auto", True), ConstantSpeedOperator(), CONFIG)
    assert not robot.closed
    np.testing.assert_array_equal(first.q, again.q)
    np.testing.assert_array_equal(first.q, fresh.q)
    robot.close()


def test_time_limit():
    class Still(ConstantSpeedOperator):
        def read(self, t_s, tool_mm):
            return self.hand.copy()

    cfg = dataclasses.replace(CONFIG, time_limit_s=0.5)
    rec = run_trial(_spec("none"), Still(), cfg)
    assert not rec.success and math.isnan(rec.completion_time_s)
    assert rec.n_ticks == 50
    np.testing.assert_allclose(rec.measured, np.broadcast_to(REFERENCE[0], (50, 3)), atol=1e-9)


def test_errors_name_the_field():
    with pytest.raises(ConfigError, match="mode"):
        _spec("autopilot")
    with pytest.raises(DataError, match="reference_mm"):
        TrialSpec(REFERENCE[:1], PLANNED, "none", False, 0)
    with pytest.raises(ConfigError, match="seed"):
        TrialSpec(REFERENCE, PLANNED, "none", False, -1)
    with pytest.raises(ConfigError, match="period_s"):
        TaskConfig(period_s=0.0)
    with pytest.raises(ConfigError, match="backend"):
        TaskConfig(backend="ros")
    outside = REFERENCE + np.array([0.0, 0.0, 60.0])
    with pytest.raises(ConfigError, match="outside the workspace"):
        run_trial(TrialSpec(outside, PLANNED, "none", False, 0), ConstantSpeedOperator(), CONFIG)


@pytest.mark.slow
def test_mujoco_backend_trial():
    pytest.importorskip("mujoco")
    cfg = dataclasses.replace(CONFIG, backend="mujoco")
    rec = run_trial(_spec("auto", True), ConstantSpeedOperator(), cfg)
    kin = run_trial(_spec("auto", True), ConstantSpeedOperator(), CONFIG)
    assert rec.success and kin.success
    # The physical servo lags the command by a little; both backends finish alike.
    assert np.abs(rec.measured - rec.commanded).max() < 0.5
    assert abs(rec.completion_time_s - kin.completion_time_s) < 0.5


def test_nested_config_has_one_path_per_setting():
    from cosurg.control import ArbitrationConfig, SharedControlConfig
    from cosurg.planning import FieldConfig

    cfg = TaskConfig(
        shared=SharedControlConfig(arbitration=ArbitrationConfig(alpha=0.3), horizon=5),
        field=FieldConfig(k_att1=2e-3),
    )
    task = TrajectoryFollowTask(REFERENCE, PLANNED, "simple", False, cfg)
    try:
        assert task.controller.field.k_att1 == 2e-3
        assert task.controller.alpha == 0.3
        assert task.controller.predicted_positions.shape == (5, 3)
        # the trial's mode replaces the configured one
        assert cfg.shared_control("none").arbitration.mode == "none"
    finally:
        task.close()
    with pytest.raises(ConfigError, match="task field: expected a FieldConfig"):
        TaskConfig(field={"k_att1": 1.0})  # type: ignore[arg-type]


def test_held_ticks_hold_the_tool_and_drop_the_carry():
    """A held tick sends the current command again, whatever the hand does."""
    task = TrajectoryFollowTask(REFERENCE, PLANNED, "auto", False, CONFIG)
    try:
        task.reset(0, REFERENCE[0])
        for k in range(20):
            task.tick(REFERENCE[0] + [0.5 * k, 0.0, 0.0])
        # A 20 mm hand jump queues 19 mm in the rate limit's carry ...
        task.tick(REFERENCE[0] + [30.0, 0.0, 0.0])
        before = np.array(task.tool_mm)
        for _ in range(10):  # ... the hold drops it, and ignores the wild hand
            task.tick(np.array([np.nan, 1e9, -1e9]), hold=True)
        np.testing.assert_allclose(task.tool_mm, before, atol=1e-9)
        rec = task.record()
        assert rec.held.tolist() == [False] * 21 + [True] * 10
        np.testing.assert_allclose(rec.commanded[-10:], np.repeat(rec.commanded[20:21], 10, 0))
        assert np.all(rec.u_a[-10:] == 0.0)
        # Motion resumes from the last hand before the hold: the tool moves by one
        # period's hand motion, not by the queued jump.
        task.tick(REFERENCE[0] + [30.1, 0.0, 0.0])
        assert np.linalg.norm(task.tool_mm - before) < 0.5
    finally:
        task.close()


# -- the compiled trial loop -------------------------------------------------------------


class _PythonOnlyPSM(KinematicPSM):
    """A KinematicPSM the compiled tick does not recognise: every tick runs through the
    objects' methods (servo_cp, step, measured_cp) as for any other backend."""


class _PythonReadParticipant:
    """A SimulatedParticipant wrapped so that run_trial calls its read() each tick."""

    def __init__(self, inner: SimulatedParticipant) -> None:
        self.inner = inner
        self.reset, self.read, self.close = inner.reset, inner.read, inner.close


@pytest.mark.parametrize(
    ("mode", "disturbance"), [("none", True), ("simple", False), ("auto", True)]
)
def test_compiled_trial_equals_the_python_tick_exactly(mode, disturbance, monkeypatch):
    """run_trial with a simulated participant and the kinematic PSM runs the compiled loop;
    with a backend or device it does not know, the Python tick calls the same maths
    through the objects: the records agree bit for bit. The 21 s limit with an
    unreachable target (radius 1 nm) runs past one block of the participant's noise."""
    cfg = TaskConfig(time_limit_s=21.0, target_radius_mm=1e-6)
    params = sample_participants(2, 3)[1]
    spec = _spec(mode, disturbance, seed=11)
    compiled_runs: list[int] = []
    run_compiled = tf._run_compiled
    monkeypatch.setattr(tf, "_run_compiled", lambda *a: compiled_runs.append(1) or run_compiled(*a))
    fast = run_trial(spec, SimulatedParticipant(params), cfg)
    device = _PythonReadParticipant(SimulatedParticipant(params))
    slow = run_trial(spec, device, cfg, robot=_PythonOnlyPSM())  # type: ignore[arg-type]
    assert compiled_runs == [1]  # the first trial only
    assert fast.n_ticks == slow.n_ticks == 2100 and not fast.success
    for f in dataclasses.fields(TrialRecord):
        a, b = getattr(fast, f.name), getattr(slow, f.name)
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and np.array_equal(a, b), f.name
        elif isinstance(a, float) and math.isnan(a):
            assert math.isnan(b), f.name
        else:
            assert a == b, f.name


def test_a_reused_task_runs_a_trial_as_a_fresh_one():
    params = sample_participants(1, 0)[0]
    spec = _spec("auto", True, seed=5)
    fresh = run_trial(spec, SimulatedParticipant(params), CONFIG)
    task = TrajectoryFollowTask(REFERENCE, PLANNED, "auto", True, CONFIG)
    run_trial_on(task, _spec("auto", True, seed=9), SimulatedParticipant(params))
    again = run_trial_on(task, spec, SimulatedParticipant(params))
    assert np.array_equal(again.measured, fresh.measured)
    assert np.array_equal(again.alpha, fresh.alpha) and again.success == fresh.success


def test_the_trial_kernel_cache_is_dropped_when_a_kernel_it_calls_changed(tmp_path, monkeypatch):
    from cosurg.task import _trial_kernel as tk

    monkeypatch.setattr(tk.run_ticks._cache, "_cache_path", str(tmp_path))
    cached = tmp_path / "_trial_kernel.run_ticks-1.py311.nbi"
    other = tmp_path / "_kernels.horizon-1.py311.nbi"
    for f in (cached, other):
        f.write_text("x")
    (tmp_path / "_trial_kernel.deps").write_text("digest of older sources")
    tk._drop_stale_cache()
    assert not cached.exists() and other.exists()
    cached.write_text("x")  # compiled again against the current sources: kept
    tk._drop_stale_cache()
    assert cached.exists()
