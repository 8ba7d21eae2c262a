"""The trajectory-following and reaching task of Sec. IV-B: one trial, tick by tick.

A trial (issue #4 §4):

* the operator is shown the *reference* path (the trial's demonstration) and
  starts with the tool at its first sample; the trial succeeds when the measured
  tool tip is within ``target_radius_mm`` of its last sample, and ends unsuccessful
  at ``time_limit_s``;
* the autonomy follows the *planned* path (the smoothed LfD path learned from the
  reference) through the potential field; the metrics measure against the reference;
* control period ``period_s`` = 10 ms, the rate of the dVRK's ROS bridge.

Tick k, at t_k = k * period_s (all positions in the task frame, mm):

1. ``hand = device.read(t_k, tool)``, where ``tool`` is the measured tip at t_k;
2. with the disturbance on and t_k >= ``disturbance_t_s``, the step d (|d| =
   ``disturbance_mm`` in a seeded uniformly random direction) is added to the hand
   from then on; through eq. (9) it moves the tool by (1 - alpha) d, spread over a
   few ticks by the controller's rate limit (``max_speed_mm_s``);
3. ``command = controller.step(hand, t_k)`` (:class:`~cosurg.control.SharedController`);
4. the command becomes a tip pose in the PSM base frame, tool pointing down
   (:class:`~cosurg.task.mapping.TaskFrame`, the one mm -> m conversion), sent with
   ``servo_cp``; the robot steps ``period_s``; the measured tip is mapped back to mm.

Row k of the :class:`TrialRecord` holds tick k: ``t[k] = t_k``, the hand, the
controller's quantities, the command, and ``measured[k]`` / ``q[k]``, the tool
*after* the robot's step, i.e. at t_k + period_s (the position the operator sees
at tick k + 1). So ``completion_time_s = t[n - 1] + period_s``.

Compiled: with the kinematic backend and a controller that runs compiled (the LMS
predictor, ``none | simple | auto``), :meth:`TrajectoryFollowTask.tick` is one call of
:func:`cosurg.task._trial_kernel.task_tick`, and :func:`run_trial` with a
:class:`~cosurg.operators.SimulatedParticipant` runs the whole trial in the compiled
loop (:func:`~cosurg.task._trial_kernel.run_ticks`). Both call the same compiled maths
as the objects' methods, which the Python tick uses for other backends and devices;
tests check that the two give the same records bit for bit.

Seeds: ``TrialSpec.seed`` is split with ``np.random.SeedSequence(seed).spawn(2)``
into the stream that draws the disturbance direction and the seed passed to the
device's ``reset`` (unless ``TrialSpec.device_seed`` is given), so the two are
independent and one integer reproduces the trial.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosurg._exports import lazy_module
from cosurg.control.arbitration import check_arbitration_mode
from cosurg.control.prediction import LMSPredictor
from cosurg.control.shared import SharedController
from cosurg.errors import ConfigError, RobotError
from cosurg.operators.base import InputDevice
from cosurg.operators.simulated import SimulatedParticipant
from cosurg.planning.polyline import Polyline
from cosurg.planning.potential_field import PotentialField
from cosurg.robot.base import RobotBackend
from cosurg.robot.registry import make_robot
from cosurg.task.config import TaskConfig
from cosurg.validate import as_points_mm

FloatArray = NDArray[np.float64]
_G = TypeVar("_G", bound=np.generic)

trial_kernel = lazy_module("cosurg.task._trial_kernel")


def _path_array(p: ArrayLike, name: str) -> FloatArray:
    return as_points_mm(p, f"trial {name}", distinct=True)


@dataclass(frozen=True, eq=False)
class TrialSpec:
    """One trial to run.

    Attributes:
        reference_mm: (M, 3) the path shown to the operator [mm] (the study passes
            ``TaskConfig.shown_path``); the start and target are its first and last
            samples; metrics measure against it.
        planned_mm: (K, 3) the smoothed LfD path the autonomy follows [mm].
        mode: ``"none"``, ``"simple"`` or ``"auto"``.
        disturbance: whether the step disturbance is applied.
        seed: the trial's seed (split into the disturbance direction and the device's seed).
        device_seed: seed passed to ``device.reset``; None derives it from ``seed``.
    """

    reference_mm: FloatArray
    planned_mm: FloatArray
    mode: str
    disturbance: bool
    seed: int
    device_seed: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "reference_mm", _path_array(self.reference_mm, "reference_mm"))
        object.__setattr__(self, "planned_mm", _path_array(self.planned_mm, "planned_mm"))
        check_arbitration_mode(self.mode)  # the three MODES, or "learned:FILE"
        for name in ("seed", "device_seed"):
            v = getattr(self, name)
            if v is None and name == "device_seed":
                continue
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 0:
                raise ConfigError(f"trial {name}: expected an integer >= 0, got {v!r}")
            object.__setattr__(self, name, int(v))
        object.__setattr__(self, "disturbance", bool(self.disturbance))


@dataclass(frozen=True, eq=False)
class TrialRecord:
    """Everything recorded in one trial, one row per tick (arrays read-only).

    Attributes:
        t: (T,) tick times t_k [s].
        hand: (T, 3) operator input incl. the disturbance [mm].
        predicted: (T, m, 3) Algorithm 2's predicted shared-control positions [mm].
        predicted_hand: (T, m, 3) the LMS predictions of the hand positions of ticks
            k + 1 .. k + m, made at tick k [mm].
        u_a: (T, 3) autonomy step from the tool [mm].
        alpha: (T,) dominance factor used for the command.
        rule: (T,) int8 fuzzy rule set: 0 conservative, 1 moderate, 2 aggressive, -1 none.
        commanded: (T, 3) commanded tip position [mm].
        measured: (T, 3) measured tip (FK of the robot's joints) after the tick's
            robot step, i.e. at t + period_s [mm].
        q: (T, 6) measured joints at the same time [rad, rad, m, rad, rad, rad].
        ik_clamped: (T,) bool, whether the robot reported clamping the command.
        held: (T,) bool, ticks on which the tool was held (a live device's dropout,
            bad sample or e-stop; never in a simulated trial).
        success: whether the target was reached in time.
        completion_time_s: time of reaching the target [s]; NaN if not reached.
        disturbance_vector_mm: (3,) the step disturbance [mm]; zeros without one.
        device_seed: the seed the device was reset with.
        period_s: the control period [s].
    """

    t: FloatArray
    hand: FloatArray
    predicted: FloatArray
    predicted_hand: FloatArray
    u_a: FloatArray
    alpha: FloatArray
    rule: NDArray[np.int8]
    commanded: FloatArray
    measured: FloatArray
    q: FloatArray
    ik_clamped: NDArray[np.bool_]
    held: NDArray[np.bool_]
    success: bool
    completion_time_s: float
    disturbance_vector_mm: FloatArray
    device_seed: int | None
    period_s: float

    @property
    def n_ticks(self) -> int:
        return int(self.t.shape[0])


def trial_seeds(seed: int) -> tuple[np.random.Generator, int]:
    """(generator of the disturbance direction, device seed) from a trial's seed."""
    dist_ss, device_seed = _split_seed(int(seed))
    return np.random.default_rng(dist_ss), device_seed


@functools.lru_cache(maxsize=16)
def _split_seed(seed: int) -> tuple[np.random.SeedSequence, int]:
    """A trial seed's two children (a trial asks twice: its device, then its task; the
    children are not mutated: ``default_rng`` only reads their state)."""
    dist_ss, dev_ss = np.random.SeedSequence(seed).spawn(2)
    return dist_ss, int(dev_ss.generate_state(1)[0])


def disturbance_vector(rng: np.random.Generator, size_mm: float) -> FloatArray:
    """(3,) step of ``size_mm`` in a direction uniform on the sphere [mm]."""
    v = rng.standard_normal(3)
    return size_mm * v / np.linalg.norm(v)


class TrajectoryFollowTask:
    """The task's state: controller, robot, record buffers; one :meth:`tick` per period.

    :func:`run_trial` drives it with an :class:`~cosurg.operators.InputDevice`, the
    Gymnasium environment with its actions.

    Args:
        reference_mm: (M, 3) reference path [mm].
        planned_mm: (K, 3) planned path [mm].
        mode: arbitration mode.
        disturbance: whether the step disturbance is applied.
        config: trial settings.
        robot: a backend to use (reset at every :meth:`reset`, never closed here);
            None creates ``config.backend`` (closed by :meth:`close`).
        outcome_only: record only what :func:`~cosurg.study.outcome.trial_outcome`
            reads: the record's ``predicted``, ``u_a``, ``commanded`` and ``q`` are NaN
            and ``ik_clamped`` False, and the controller skips what only they need
            (:attr:`SharedController.outcome_only`); the trial is the same, bit for bit.

    Raises:
        ConfigError: the start or target lies outside the workspace, or the start
            pose is not reachable by the robot.
    """

    def __init__(
        self,
        reference_mm: ArrayLike,
        planned_mm: ArrayLike,
        mode: str,
        disturbance: bool,
        config: TaskConfig | None = None,
        robot: RobotBackend | None = None,
        *,
        outcome_only: bool = False,
    ) -> None:
        self.config = cfg = config if config is not None else TaskConfig()
        self.reference_mm = _path_array(reference_mm, "reference_mm")
        self.planned_mm = _path_array(planned_mm, "planned_mm")
        self.start_mm = self.reference_mm[0]
        self.target_mm = self.reference_mm[-1]
        ws = cfg.workspace
        for name, p in (
            ("start (reference_mm[0])", self.start_mm),
            ("target (reference_mm[-1])", self.target_mm),
        ):
            if not bool(ws.contains(p)):
                raise ConfigError(
                    f"trial {name}: {p.tolist()} mm lies outside the workspace "
                    f"[{list(ws.lo)}, {list(ws.hi)}] mm"
                )
        self.mode = mode
        self.disturbance = bool(disturbance)
        self.frame = cfg.task_frame()
        pf = PotentialField(self.planned_mm, self.target_mm, cfg.field)
        self.controller = SharedController(
            pf,
            cfg.shared_control(mode),
            LMSPredictor(cfg.lms),
            period_s=cfg.period_s,
            workspace=cfg.workspace,
        )
        self.controller.outcome_only = outcome_only
        self.reference_path = Polyline(self.reference_mm)
        self._owns_robot = robot is None
        self.robot = make_robot(cfg.backend) if robot is None else robot
        try:
            start = self.robot.kinematics.solve(self.frame.tip_pose_m(self.start_mm))
        except RobotError:
            self.close()
            raise
        if start.clamped:
            self.close()
            raise ConfigError(
                f"trial start {self.start_mm.tolist()} mm: the robot cannot reach "
                f"it with the tool down ({start.reason})"
            )
        self._q_start = start.q
        n, m = cfg.n_ticks_max, cfg.shared.horizon
        self._t = np.zeros(n)
        self._hand = np.zeros((n, 3))
        self._pred = np.zeros((n, m, 3))
        self._pred_hand = np.zeros((n, m, 3))
        self._u_a = np.zeros((n, 3))
        self._alpha = np.zeros(n)
        self._rule = np.zeros(n, dtype=np.int8)
        self._cmd = np.zeros((n, 3))
        self._meas = np.zeros((n, 3))
        self._q = np.zeros((n, 6))
        self._clamped = np.zeros(n, dtype=np.bool_)
        self._held = np.zeros(n, dtype=np.bool_)
        self._pose = self.frame.tip_pose_m(self.start_mm)
        self._tool = np.zeros(3)
        self.tool_mm = self._tool.view()
        """(3,) measured tip position now [mm] (read-only view, updated by every tick)."""
        self.tool_mm.flags.writeable = False
        self._hand_in = [0.0, 0.0, 0.0]
        self._period = float(cfg.period_s)
        self._k_dist = math.ceil(round(cfg.disturbance_t_s / cfg.period_s, 6))
        self._r2 = float(cfg.target_radius_mm) ** 2
        self._tx, self._ty, self._tz = self.target_mm.tolist()
        self._d: tuple[float, ...] = (0.0, 0.0, 0.0)
        self._disturbance_vector = np.zeros(3)
        self._device_seed: int | None = None
        self._k = 0
        self.done = True
        self.success = False
        self._task_par = np.zeros(11)
        self._record_all = not outcome_only
        if outcome_only:  # never written: NaN (ik_clamped False), see the Args
            for a in (self._pred, self._u_a, self._cmd, self._q):
                a[:] = np.nan
        self._compiled: tuple[object, ...] | None = self._compiled_args()

    def _compiled_args(self) -> tuple[object, ...] | None:
        """The compiled tick's arguments after the hand and k (None: not available).

        Available for the kinematic backend (exactly :class:`KinematicPSM`) with a
        controller whose prediction and arbitration are compiled; the arrays are the
        objects' own state, which the compiled tick advances in place.
        """
        from cosurg.robot.kinematic import KinematicPSM
        from cosurg.robot.psm import _Q_HI

        ctrl, robot = self.controller, self.robot
        if type(robot) is not KinematicPSM or not ctrl.compiled:
            return None
        kin = robot.kinematics
        frame = np.ascontiguousarray(self.frame.T_base_task[:3, :4])
        return (
            self._task_par,
            *ctrl._step_args,
            robot._goal,
            robot._setpoint,
            kin._home,
            kin._cmd_lo,
            _Q_HI,
            robot._qdot_max * self._period,
            self._pose,
            np.zeros(6),
            np.zeros(6),
            np.zeros((4, 4)),
            frame,
            self._tool,
            self._t,
            self._hand,
            self._pred,
            self._pred_hand,
            self._u_a,
            self._alpha,
            self._rule,
            self._cmd,
            self._meas,
            self._q,
            self._clamped,
            self._held,
        )

    def _compiled_ready(self) -> bool:
        """Whether the next tick can run compiled (nothing set from outside the tick)."""
        robot = self.robot
        return (
            self._compiled is not None
            and self.controller.compiled
            and robot._move is None
            and robot._jaw_goal == robot._jaw_setpoint
            and not robot.closed
        )

    def _end_compiled(self, k: int, status: int) -> bool:
        """State after compiled ticks up to k (status: running, success, time limit)."""
        self.robot._time_s = float(self._task_par[10])  # advanced by the kernel, tick by tick
        self.controller.t = (k - 1) * self._period
        self._k = k
        self.success = status == 1
        self.done = status != 0
        return self.done

    @property
    def n_ticks(self) -> int:
        """Ticks run since the last :meth:`reset`."""
        return self._k

    @property
    def time_s(self) -> float:
        """Time of the next tick [s]."""
        return self._k * self._period

    def reset(self, seed: int, hand_mm: ArrayLike, device_seed: int | None = None) -> None:
        """Start a trial: robot and controller at the start, the disturbance drawn from ``seed``.

        Args:
            seed: the trial's seed (see :func:`trial_seeds`).
            hand_mm: (3,) the operator's initial hand position [mm].
            device_seed: recorded in the :class:`TrialRecord` (the device's seed).
        """
        rng, _ = trial_seeds(seed)
        d = disturbance_vector(rng, self.config.disturbance_mm)
        self._disturbance_vector[:] = d if self.disturbance else 0.0
        self._d = tuple(self._disturbance_vector.tolist())
        self._task_par[:] = (
            self._period, self._k_dist, *self._d, self._r2, self._tx, self._ty, self._tz,
            float(self.robot.kinematics.tip_offset_m), self.robot.time_s,
        )  # fmt: skip
        self._device_seed = device_seed
        self.robot.reset(self._q_start)
        self.controller.reset(self.start_mm, hand_mm)
        self.frame.position_into(self.robot.measured_cp(), self._tool)
        self._k = 0
        self.done = False
        self.success = False

    def tick(self, hand_mm: FloatArray | Sequence[float], hold: bool = False) -> bool:
        """One control period with the operator's hand position (3,) [mm]; True when done.

        With ``hold`` (a live device's dropout, a bad sample, an e-stop) the tool holds
        where it is: the controller takes no step (:meth:`SharedController.hold`), the
        hand is recorded but not used, and the robot is sent its current command again.

        Raises:
            ConfigError: if called after the trial ended (call :meth:`reset`).
        """
        if self.done:
            raise ConfigError(
                "task tick: the trial has ended (success or time limit); call reset() first"
            )
        k = self._k
        t = k * self._period
        if isinstance(hand_mm, np.ndarray):
            hx, hy, hz = hand_mm.tolist()
        else:
            hx, hy, hz = (float(v) for v in hand_mm)
        if not hold and self._compiled is not None and self._compiled_ready():
            self._task_par[10] = self.robot.time_s
            args = self._compiled
            status = trial_kernel().task_tick(float(hx), float(hy), float(hz), k, *args)
            return self._end_compiled(k + 1, status)
        if k >= self._k_dist:
            dx, dy, dz = self._d
            hx, hy, hz = hx + dx, hy + dy, hz + dz
        h = self._hand_in
        h[0], h[1], h[2] = hx, hy, hz
        hand = self._hand[k]
        hand[0], hand[1], hand[2] = hx, hy, hz
        ctrl = self.controller
        cmd = ctrl.hold(t) if hold else ctrl.step(h, t)
        self._held[k] = hold
        self._t[k] = t
        self._pred_hand[k] = ctrl.predicted_hand
        if self._record_all:
            self._cmd[k] = cmd
            self._pred[k] = ctrl.predicted_positions
            self._u_a[k] = ctrl.u_a
        self._alpha[k] = ctrl.alpha
        self._rule[k] = ctrl.rule_index
        x, y, z = cmd.tolist()
        pose = self._pose
        self.frame.pose_into(x, y, z, pose)
        robot = self.robot
        clamped = robot.servo_cp(pose).clamped
        robot.step(self._period)
        if self._record_all:
            self._clamped[k] = clamped
            self._q[k] = robot.measured_js()
        tool = self._tool
        self.frame.position_into(robot.measured_cp(), tool)
        self._meas[k] = tool
        self._k = k = k + 1
        mx, my, mz = tool.tolist()
        ex, ey, ez = mx - self._tx, my - self._ty, mz - self._tz
        if ex * ex + ey * ey + ez * ez <= self._r2:
            self.success = self.done = True
        elif k >= self._t.shape[0]:
            self.done = True
        return self.done

    def record(self) -> TrialRecord:
        """The record of the trial so far (copies, trimmed to the ticks run)."""
        n = self._k

        unwritten = () if self._record_all else (self._pred, self._u_a, self._cmd, self._q)

        def cut(a: NDArray[_G]) -> NDArray[_G]:
            # buffers never written (outcome_only) are shared as views, the others copied
            out = a[:n] if any(a is b for b in unwritten) else a[:n].copy()
            out.flags.writeable = False
            return out

        dv = self._disturbance_vector.copy()
        dv.flags.writeable = False
        return TrialRecord(
            t=cut(self._t),
            hand=cut(self._hand),
            predicted=cut(self._pred),
            predicted_hand=cut(self._pred_hand),
            u_a=cut(self._u_a),
            alpha=cut(self._alpha),
            rule=cut(self._rule),
            commanded=cut(self._cmd),
            measured=cut(self._meas),
            q=cut(self._q),
            ik_clamped=cut(self._clamped),
            held=cut(self._held),
            success=self.success,
            completion_time_s=n * self._period if self.success else math.nan,
            disturbance_vector_mm=dv,
            device_seed=self._device_seed,
            period_s=self._period,
        )

    def close(self) -> None:
        """Close the robot if this task created it. Idempotent."""
        if self._owns_robot:
            self.robot.close()


def run_trial(
    spec: TrialSpec,
    device: InputDevice,
    config: TaskConfig | None = None,
    robot: RobotBackend | None = None,
) -> TrialRecord:
    """Run one trial: the device drives the hand, the shared controller the tool.

    Args:
        spec: paths, mode, disturbance and seed.
        device: the operator; reset here with the reference, start, target, period
            and the device seed, then read once per tick (never closed here).
        config: trial settings; ``TaskConfig()`` if omitted.
        robot: a backend to reuse (it is reset to the start pose, left open); None
            creates ``config.backend`` for this trial and closes it at the end.

    Returns:
        The trial's record.
    """
    config = config if config is not None else TaskConfig()
    task = TrajectoryFollowTask(
        spec.reference_mm, spec.planned_mm, spec.mode, spec.disturbance, config, robot
    )
    try:
        return run_trial_on(task, spec, device)
    finally:
        task.close()


def run_trial_on(task: TrajectoryFollowTask, spec: TrialSpec, device: InputDevice) -> TrialRecord:
    """:func:`run_trial` on a task built for ``spec``'s paths, mode and disturbance.

    A task can run any number of trials one after the other (each starts with
    :meth:`TrajectoryFollowTask.reset`); reusing one saves building it per trial.
    """
    _, derived = trial_seeds(spec.seed)
    device_seed = derived if spec.device_seed is None else spec.device_seed
    period = task.config.period_s
    hand0 = device.reset(spec.reference_mm, task.start_mm, task.target_mm, period, device_seed)
    task.reset(spec.seed, hand0, device_seed)
    if type(device) is SimulatedParticipant and task._compiled_ready():
        _run_compiled(task, device)
        return task.record()
    read, tick, tool = device.read, task.tick, task.tool_mm
    k = 0
    while not tick(read(k * period, tool)):
        k += 1
    return task.record()


def _run_compiled(task: TrajectoryFollowTask, device: SimulatedParticipant) -> None:
    """The whole trial in the compiled loop (:func:`cosurg.task._trial_kernel.run_ticks`)."""
    run_ticks = trial_kernel().run_ticks
    assert task._compiled is not None
    while True:
        device.ensure_noise()  # the next block when the last one is used up
        k, status = run_ticks(task.n_ticks, *device.state, *task._compiled)  # type: ignore[arg-type]
        if task._end_compiled(k, status):
            return


@functools.cache
def bundled_path(path: int) -> tuple[FloatArray, FloatArray]:
    """(reference_mm, planned_mm) of bundled path 1..4, learned once per process (~1 s)."""
    from cosurg.demos import load_bundled
    from cosurg.planning.rollout import plan_from_demonstration

    demo = load_bundled(path)
    reference = np.array(demo.positions, dtype=np.float64)
    reference.flags.writeable = False
    planned = plan_from_demonstration(reference, name=f"bundled path {path}").plan.smooth_mm
    planned = np.array(planned, dtype=np.float64)
    planned.flags.writeable = False
    return reference, planned
