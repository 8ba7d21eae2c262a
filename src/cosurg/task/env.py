"""The trajectory-following task as a Gymnasium environment, ready for RL (issue #11).

``gymnasium.make("cosurg/TrajectoryFollow-v0")`` (path 1, step disturbance, ``mode="auto"``,
kinematic robot); the agent plays the operator. It passes Gymnasium's and
Stable-Baselines3's ``check_env`` with no warning, and ``make_vec_env(ENV_ID, n_envs=4)``
works with no ``env_kwargs``; a ``SubprocVecEnv`` worker, a fresh process, registers the
environments when given the id ``"cosurg:cosurg/TrajectoryFollow-v0"`` (Gymnasium imports
the module before the ``:``).

* **Action** (``action="relative"``, default): ``Box(-1, 1, (3,), float32)``, the hand's
  motion this period as a fraction of the maximum hand speed:
  ``hand += clip(a, -1, 1) * max_hand_speed_mm_s * period_s`` [mm] (default 50 mm/s, i.e.
  0.5 mm per 10 ms period, twice a fast participant's speed and half the tool's rate
  limit). The hand is not bounded: the tool is kept in the workspace by the controller,
  and since only the hand's *motion* moves the tool (eq. 9), a hand that were clipped at
  a wall would jam (the hand-to-tool offset drifts and the tool can no longer be moved
  towards that wall). ``action="absolute"``: ``Box(-1, 1, (3,), float32)`` mapped
  linearly onto the workspace grown by its own size on every side (the hand's
  position, three times the box per axis, so the offset can drift by a box before the
  hand meets a bound). A NaN coordinate keeps the previous hand coordinate. With
  ``disturbance=True`` the step disturbance is added to the hand from
  ``disturbance_t_s`` on (by the task, as in :func:`~cosurg.task.run_trial`).
* **Observation** (``observation="box"``, default): ``Box(-1, 1, (24,), float32)``, what
  the dynamics depend on, each part scaled and clipped to [-1, 1]:

  ===========  ====  ============================================================
  part         size  value and scale
  ===========  ====  ============================================================
  tool         3     measured tool in the workspace, ``-1`` at ``lo``, ``+1`` at ``hi``
  to_target    3     target - tool, divided by the workspace size per axis
  to_path      3     closest reference point - tool, divided by ``PATH_SCALE_MM``
  tangent      3     unit tangent of the reference at that point
  hand_offset  3     previous hand - tool, divided by the workspace size
  hand_step    3     previous hand motion u_h, divided by the maximum hand step
  alpha        1     2 alpha - 1 (alpha of the last tick)
  rule_set     3     one-hot conservative / moderate / aggressive (all 0 outside
                     ``"auto"`` and before the first tick)
  time         1     2 t / time_limit_s - 1 (the disturbance comes at a fixed time)
  progress     1     2 s / L - 1, arc length of the tool's closest reference point
  ===========  ====  ============================================================

  ``observation="dict"`` gives the same parts as a ``Dict`` of ``Box(-1, 1)`` (keys as
  above). The controller's LMS filter state (eq. 10-11) and its rate-limit carry are not
  observed (the carry is zero unless the hand jumps by more than the rate limit).
* **Reward** (``reward="progress"``, default):
  ``r = W_PROGRESS * (p_{k+1} - p_k) - W_ERROR * d_mm * period_s + W_SUCCESS [success]``,
  where p is the progress above in [0, 1] and d the distance [mm] from the measured tool
  to the reference path (the one the metrics use): the return is progress and success
  minus the integrated path error [mm s]. ``reward="path_error"`` gives ``-d_mm`` per
  step, the metric alone (staying at the start on the path scores well with it).
* **Termination**: ``terminated`` on success (tool within ``target_radius_mm`` of the
  target), ``truncated`` at ``time_limit_s``.
* **info**: ``alpha``, ``rule`` (0..2 for conservative/moderate/aggressive in ``"auto"``;
  -1 in the other modes and at reset), ``rule_set`` (name or None),
  ``distance_to_path_mm`` (to the reference), ``distance_to_planned_mm`` (the
  controller's d), ``t_s``, ``tool_mm``, ``hand_mm``, ``commanded_mm``, ``progress``,
  ``success``.
* **Seeding**: ``reset(seed=s)`` draws the disturbance exactly as
  ``run_trial(TrialSpec(..., seed=s))``; ``reset()`` without a seed draws a trial
  seed from ``self.np_random``. Everything else is deterministic.
* **Rendering**: ``render_mode="rgb_array"`` returns a (480, 640, 3) uint8 image;
  ``renderer="mujoco"`` draws the PSM with MuJoCo's offscreen renderer (EGL or OSMesa,
  as :meth:`cosurg.robot.mujoco_backend.MujocoPSM.render`; the arm at the robot's
  measured joints, whatever the backend), ``renderer="matplotlib"`` draws the task
  (reference, planned path, tool trail, target, alpha) in two views with matplotlib's
  Agg backend; ``"auto"`` (default) is MuJoCo where an offscreen GL context opens and
  matplotlib elsewhere. Measured on this 2-core VM with Mesa's software EGL: MuJoCo
  0.11 s per 320x240 frame, matplotlib 0.15-0.2 s. ``render_mode="human"`` opens the
  live viewer's viser page (:class:`cosurg.live.viewer.Viewer`, on 127.0.0.1) when
  viser is installed, else a matplotlib window; ``render()`` then updates it.

**Table I rewards jittery input in ``mode="auto"``.** The fuzzy rules raise alpha when
the predicted motion is long and off the planned direction, and lower it when it is
short and on it, whatever the rule set. A policy that jitters therefore hands control
to the autonomy (alpha -> 0.9), which then finishes the task, while a steady policy
drives alpha to 0 and must move the tool itself. PPO finds the jitter: a stochastic
policy that succeeds only through its own sampling noise, and fails when run
deterministically. Train in ``"none"`` to learn steering, or evaluate the policy the
way it was trained (the benchmark reports both).

``path`` selects the bundled demonstration 1..4 (the reference; ``trial=`` is its
deprecated former name, accepted with a warning until the next version); the planned
path is learned from it with exact deep MaxEnt IRL once per process per path (about 1-3
s). Pass ``reference_mm=`` and/or ``planned_mm=`` to use your own paths (a reference
without a planned path is learned from too). MuJoCo is imported only for
``backend="mujoco"`` or the MuJoCo renderer.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from cosurg.control.fuzzy import RULE_SETS
from cosurg.control.prediction import kernels
from cosurg.errors import ConfigError
from cosurg.planning.rollout import plan_from_demonstration
from cosurg.task.config import TaskConfig
from cosurg.task.trajectory_follow import TrajectoryFollowTask, TrialRecord, bundled_path

FloatArray = NDArray[np.float64]

MAX_HAND_SPEED_MM_S = 50.0
"""Default maximum hand speed of the relative action [mm/s]."""
PATH_SCALE_MM = 10.0
"""Scale of the tool-to-path vector in the observation [mm] (clipped beyond)."""
W_PROGRESS = 10.0
"""Reward for the whole path's progress (from start to target)."""
W_ERROR = 1.0
"""Reward weight of the integrated path error [1 / (mm s)]."""
W_SUCCESS = 10.0
"""Reward on reaching the target."""

OBS_PARTS: tuple[tuple[str, int], ...] = (
    ("tool", 3),
    ("to_target", 3),
    ("to_path", 3),
    ("tangent", 3),
    ("hand_offset", 3),
    ("hand_step", 3),
    ("alpha", 1),
    ("rule_set", 3),
    ("time", 1),
    ("progress", 1),
)
"""Parts of the observation in order, with their sizes."""
OBS_SIZE = sum(n for _, n in OBS_PARTS)

ACTIONS = ("relative", "absolute")
OBSERVATIONS = ("box", "dict")
REWARDS = ("progress", "path_error")
RENDERERS = ("auto", "mujoco", "matplotlib")
RENDER_SIZE = (480, 640)
"""(height, width) of ``rgb_array`` frames [px]."""


class UnsupportedRenderMode(ConfigError, gym.error.UnsupportedMode):
    """A ``render_mode`` the environment does not have (Gymnasium's ``UnsupportedMode``)."""


def _choice(name: str, value: object, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise ConfigError(f"TrajectoryFollowEnv {name}: expected one of {allowed}, got {value!r}")
    return str(value)


class TrajectoryFollowEnv(gym.Env[Any, np.ndarray]):
    """The task of Sec. IV-B with the agent as the operator (see the module docstring).

    Args:
        path: bundled demonstration 1..4 (ignored when ``reference_mm`` is given).
        disturbance: apply the step disturbance.
        mode: ``"none"``, ``"simple"``, ``"auto"`` or ``"learned:FILE"``.
        backend: robot backend; overrides ``config.backend``.
        config: trial settings; ``TaskConfig()`` if omitted.
        reference_mm: (M, 3) reference path [mm] instead of the bundled one.
        planned_mm: (K, 3) planned path [mm]; learned from the reference if omitted.
        render_mode: None, ``"rgb_array"`` or ``"human"``.
        action: ``"relative"`` (default) or ``"absolute"``.
        observation: ``"box"`` (default) or ``"dict"``.
        reward: ``"progress"`` (default) or ``"path_error"``.
        max_hand_speed_mm_s: hand speed at ``|a_i| = 1`` of the relative action [mm/s].
        renderer: ``"auto"``, ``"mujoco"`` or ``"matplotlib"`` (for ``"rgb_array"``).
        trial: deprecated name of ``path``.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array", "human"], "render_fps": 25}

    def __init__(
        self,
        path: int = 1,
        disturbance: bool = True,
        mode: str = "auto",
        backend: str = "kinematic",
        config: TaskConfig | None = None,
        reference_mm: ArrayLike | None = None,
        planned_mm: ArrayLike | None = None,
        render_mode: str | None = None,
        *,
        action: str = "relative",
        observation: str = "box",
        reward: str = "progress",
        max_hand_speed_mm_s: float = MAX_HAND_SPEED_MM_S,
        renderer: str = "auto",
        trial: int | None = None,
    ) -> None:
        if trial is not None:
            warnings.warn(
                "TrajectoryFollowEnv(trial=...) is deprecated; use path=...",
                DeprecationWarning,
                stacklevel=2,
            )
            path = trial
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise UnsupportedRenderMode(
                f"render_mode: expected None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        self.action_type = _choice("action", action, ACTIONS)
        self.observation_type = _choice("observation", observation, OBSERVATIONS)
        self.reward_type = _choice("reward", reward, REWARDS)
        self.renderer = _choice("renderer", renderer, RENDERERS)
        v = max_hand_speed_mm_s
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0.0):
            raise ConfigError(
                f"TrajectoryFollowEnv max_hand_speed_mm_s: expected a finite value > 0, got {v!r}"
            )
        cfg = config if config is not None else TaskConfig()
        if backend != cfg.backend:
            cfg = dataclasses.replace(cfg, backend=backend)
        if reference_mm is None:
            reference, planned_default = bundled_path(path)
            planned = planned_default if planned_mm is None else planned_mm
        else:
            reference = np.asarray(reference_mm, dtype=np.float64)
            if planned_mm is None:
                planned = plan_from_demonstration(reference, name="reference_mm").plan.smooth_mm
            else:
                planned = planned_mm
        self.config = cfg
        self.task = TrajectoryFollowTask(reference, planned, mode, disturbance, cfg)
        self.render_mode = render_mode
        ws = cfg.workspace
        self._lo, self._hi = np.asarray(ws.lo_mm, float), np.asarray(ws.hi_mm, float)
        self._size = self._hi - self._lo
        self._centre = 0.5 * (self._lo + self._hi)
        self.max_hand_step_mm = float(v) * cfg.period_s
        """Hand motion at ``|a_i| = 1`` of the relative action [mm per period]."""
        self._hand_lo, self._hand_hi = self._lo - self._size, self._hi + self._size
        self.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        if self.observation_type == "box":
            self.observation_space = spaces.Box(-1.0, 1.0, shape=(OBS_SIZE,), dtype=np.float32)
        else:
            self.observation_space = spaces.Dict(  # type: ignore[assignment]
                {k: spaces.Box(-1.0, 1.0, shape=(n,), dtype=np.float32) for k, n in OBS_PARTS}
            )
        ref = self.task.reference_path
        self._length = float(ref.s_mm[-1])
        seg_len = np.diff(ref.s_mm)
        self._tangents = np.diff(ref.points, axis=0) / np.where(seg_len > 0, seg_len, 1.0)[:, None]
        # the compiled closest-point query of the controller, on the reference
        self._ref_geo = kernels().make_geo(ref.points, np.zeros_like(ref.points), ref.s_mm)
        self._point = np.zeros(3)
        self._hand = np.array(self.task.start_mm)
        self._prev_hand = np.array(self.task.start_mm)
        self._obs = np.zeros(OBS_SIZE, dtype=np.float64)
        self._progress = 0.0
        self._closest_d = 0.0
        self._view: Any = None
        self.viewer_url: str | None = None
        """URL of the viser page in ``render_mode="human"`` (once rendered)."""

    # -- observation -----------------------------------------------------------

    def _observe(self) -> Any:
        task, o = self.task, self._obs
        tool = task.tool_mm
        x, y, z = tool.tolist()
        dist, cx, cy, cz, seg, s = kernels().closest(x, y, z, self._ref_geo)
        self._closest_d = float(dist)
        self._progress = min(max(float(s) / self._length, 0.0), 1.0)
        point = self._point
        point[0], point[1], point[2] = cx, cy, cz
        ctrl = task.controller
        r = ctrl.rule_index if task.n_ticks else -1
        o[0:3] = 2.0 * (tool - self._centre) / self._size
        o[3:6] = (task.target_mm - tool) / self._size
        o[6:9] = (point - tool) / PATH_SCALE_MM
        o[9:12] = self._tangents[seg]
        o[12:15] = (self._hand - tool) / self._size
        o[15:18] = (self._hand - self._prev_hand) / self.max_hand_step_mm
        o[18] = 2.0 * float(ctrl.alpha) - 1.0
        o[19:22] = 0.0
        if r >= 0:
            o[19 + r] = 1.0
        o[22] = 2.0 * task.time_s / self.config.time_limit_s - 1.0
        o[23] = 2.0 * self._progress - 1.0
        np.clip(o, -1.0, 1.0, out=o)
        np.nan_to_num(o, copy=False, nan=0.0)
        flat = o.astype(np.float32)
        if self.observation_type == "box":
            return flat
        out, i = {}, 0
        for k, n in OBS_PARTS:
            out[k] = flat[i : i + n].copy()
            i += n
        return out

    def _info(self) -> dict[str, Any]:
        task = self.task
        ctrl = task.controller
        r = ctrl.rule_index if task.n_ticks else -1  # no rule set before the first tick
        return {
            "alpha": float(ctrl.alpha),
            "rule": int(r),
            "rule_set": RULE_SETS[r] if r >= 0 else None,
            "distance_to_path_mm": self._closest_d,
            "distance_to_planned_mm": float(ctrl.d_mm),
            "t_s": task.time_s,
            "tool_mm": np.array(task.tool_mm),
            "hand_mm": self._hand.copy(),
            "commanded_mm": np.array(ctrl.tool_position),
            "progress": self._progress,
            "success": task.success,
        }

    # -- Gymnasium API -------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        super().reset(seed=seed)
        trial_seed = seed if seed is not None else int(self.np_random.integers(0, 2**63 - 1))
        self._hand[:] = self.task.start_mm
        self._prev_hand[:] = self.task.start_mm
        self.task.reset(trial_seed, self._hand)
        obs = self._observe()
        if self._view is not None:
            self._view.new_episode()
        if self.render_mode == "human":
            self.render()
        return obs, self._info()

    def step(self, action: ArrayLike) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (3,):
            raise ConfigError(f"action: expected shape (3,), got {a.shape}")
        hand = self._hand
        self._prev_hand[:] = hand
        a = np.clip(a, -1.0, 1.0)  # NaN stays NaN: that coordinate keeps the hand
        if self.action_type == "relative":
            target = hand + a * self.max_hand_step_mm
        else:
            target = self._hand_lo + 0.5 * (a + 1.0) * (self._hand_hi - self._hand_lo)
        np.copyto(hand, target, where=~np.isnan(target))
        p0 = self._progress
        self.task.tick(hand)
        obs = self._observe()
        terminated = self.task.success
        truncated = self.task.done and not terminated
        d = self._closest_d
        if self.reward_type == "progress":
            reward = W_PROGRESS * (self._progress - p0) - W_ERROR * d * self.config.period_s
            if terminated:
                reward += W_SUCCESS
        else:
            reward = -d
        if self._view is not None:
            self._view.add_tick()
        if self.render_mode == "human":
            self.render()
        return obs, float(reward), terminated, truncated, self._info()

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        """The current frame: (480, 640, 3) uint8 in ``"rgb_array"``; None otherwise."""
        if self.render_mode is None:
            gym.logger.warn(
                "You are calling render method without specifying any render mode. "
                "You can specify the render_mode at initialization, "
                f'e.g. gym.make("{getattr(self.spec, "id", "cosurg/TrajectoryFollow-v0")}", '
                'render_mode="rgb_array")'
            )
            return None
        if self._view is None:
            self._view = _make_view(self, self.render_mode, self.renderer)
            self._view.new_episode()
        return self._view.draw()

    def record(self) -> TrialRecord:
        """The per-tick record of the current episode."""
        return self.task.record()

    def close(self) -> None:
        if self._view is not None:
            self._view.close()
            self._view = None
        self.task.close()
        super().close()


# -- rendering ---------------------------------------------------------------------


def _make_view(env: TrajectoryFollowEnv, render_mode: str, renderer: str) -> Any:
    if render_mode == "human":
        try:
            return _VisView(env)
        except ImportError:
            return _MplView(env, interactive=True)
    if renderer in ("auto", "mujoco"):
        try:
            return _MujocoView(env)
        except Exception as err:  # noqa: BLE001 - no GL here: fall back (or say why)
            if renderer == "mujoco":
                raise ConfigError(f"TrajectoryFollowEnv renderer='mujoco': {err}") from err
    return _MplView(env, interactive=False)


class _MujocoView:
    """The PSM drawn by MuJoCo offscreen, at the task robot's measured joints."""

    name = "mujoco"

    def __init__(self, env: TrajectoryFollowEnv) -> None:
        from cosurg.robot.mujoco_backend import MujocoPSM

        self.env = env
        self.psm = MujocoPSM(env.task.robot.kinematics)
        try:
            self.draw()  # opens the GL context; raises if there is none
        except BaseException:
            self.psm.close()
            raise

    def new_episode(self) -> None:
        pass

    def add_tick(self) -> None:
        pass

    def draw(self) -> np.ndarray:
        self.psm.reset(self.env.task.robot.measured_js())
        h, w = RENDER_SIZE
        return self.psm.render(w, h)

    def close(self) -> None:
        self.psm.close()


class _MplView:
    """The task in two views (x-y from above, x-z from the front), matplotlib."""

    name = "matplotlib"

    def __init__(self, env: TrajectoryFollowEnv, *, interactive: bool) -> None:
        import matplotlib

        if interactive:
            import matplotlib.pyplot as plt

            self.fig = plt.figure(figsize=(6.4, 4.8), dpi=100)
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self.fig = Figure(figsize=(6.4, 4.8), dpi=100)
            FigureCanvasAgg(self.fig)
        del matplotlib
        self.env, self.interactive = env, interactive
        task = env.task
        ref, plan, tgt = task.reference_mm, task.planned_mm, task.target_mm
        lo, hi = env._lo, env._hi
        axes = self.fig.subplots(1, 2)
        self.trail: list[Any] = []
        self.tool: list[Any] = []
        for ax, (i, j), title in zip(
            axes, ((0, 1), (0, 2)), ("top (x-y)", "front (x-z)"), strict=True
        ):
            ax.plot(ref[:, i], ref[:, j], color="0.6", lw=3, label="reference")
            ax.plot(plan[:, i], plan[:, j], "--", color="tab:blue", lw=1, label="planned")
            ax.plot([tgt[i]], [tgt[j]], "o", ms=10, mfc="none", mec="tab:green", mew=2)
            (tr,) = ax.plot([], [], color="tab:red", lw=1)
            (tl,) = ax.plot([], [], "o", color="tab:red", ms=6)
            self.trail.append(tr)
            self.tool.append(tl)
            ax.set_xlim(lo[i], hi[i])
            ax.set_ylim(lo[j], hi[j])
            ax.set_aspect("equal")
            ax.set_title(title, fontsize=9)
            ax.set_xlabel("xyz"[i] + " [mm]", fontsize=8)
            ax.set_ylabel("xyz"[j] + " [mm]", fontsize=8)
            ax.tick_params(labelsize=7)
        axes[0].legend(fontsize=7, loc="upper left")
        self.title = self.fig.suptitle("", fontsize=10)
        self.fig.tight_layout()
        self.points: list[FloatArray] = []

    def new_episode(self) -> None:
        self.points = [np.array(self.env.task.tool_mm)]

    def add_tick(self) -> None:
        self.points.append(np.array(self.env.task.tool_mm))

    def draw(self) -> np.ndarray | None:
        env = self.env
        pts = np.array(self.points) if self.points else np.array([env.task.tool_mm])
        for line, dot, (i, j) in zip(self.trail, self.tool, ((0, 1), (0, 2)), strict=True):
            line.set_data(pts[:, i], pts[:, j])
            dot.set_data(pts[-1:, i], pts[-1:, j])
        info = env._info()
        rs = info["rule_set"] or "-"
        self.title.set_text(
            f"{env.task.mode}  t = {info['t_s']:.2f} s  alpha = {info['alpha']:.2f} ({rs})  "
            f"d = {info['distance_to_path_mm']:.2f} mm"
        )
        canvas = self.fig.canvas
        canvas.draw()
        if self.interactive:
            canvas.flush_events()
            import matplotlib.pyplot as plt

            plt.pause(0.001)
            return None
        buf = np.asarray(canvas.buffer_rgba())  # type: ignore[attr-defined]
        h, w = RENDER_SIZE
        return np.ascontiguousarray(buf[:h, :w, :3])

    def close(self) -> None:
        if self.interactive:
            import matplotlib.pyplot as plt

            plt.close(self.fig)


class _VisView:
    """``"human"``: the participant's viser page of the live viewer (127.0.0.1)."""

    name = "viser"

    def __init__(self, env: TrajectoryFollowEnv) -> None:
        import viser  # noqa: F401  (ImportError: fall back to matplotlib)

        from cosurg.live.loop import LiveSlot
        from cosurg.live.viewer import TrialScene, Viewer

        self.env = env
        task = env.task
        self.slot = LiveSlot(env.config.shared.horizon)
        with warnings.catch_warnings():
            # viser 1.1 deprecates the theme argument the live viewer passes (its module's
            # business, not an RL user's): keep check_env free of warnings
            warnings.filterwarnings("ignore", message="`control_layout` is deprecated")
            self.viewer = Viewer(task.frame, env.config.workspace, self.slot)
        self.viewer.show_trial(
            TrialScene(
                reference_mm=task.reference_mm,
                planned_mm=task.planned_mm,
                start_mm=task.start_mm,
                target_mm=task.target_mm,
                target_radius_mm=env.config.target_radius_mm,
            )
        )
        env.viewer_url = self.viewer.url
        print(f"cosurg: viewer at {self.viewer.url}", file=sys.stderr)

    def new_episode(self) -> None:
        pass

    def add_tick(self) -> None:
        pass

    def draw(self) -> None:
        task, ctrl = self.env.task, self.env.task.controller
        self.slot.write(
            task.n_ticks,
            task.time_s,
            task.tool_mm,
            self.env._hand,
            float(ctrl.alpha),
            int(ctrl.rule_index),
            False,
            task.robot.measured_js(),
            ctrl.predicted_positions,
        )
        return None

    def close(self) -> None:
        self.viewer.close()
