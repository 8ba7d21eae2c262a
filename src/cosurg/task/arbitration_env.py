"""``cosurg/Arbitration-v0``: learn the dominance factor alpha (issue #11 §2).

The agent is the arbitration policy; the operator is a
:class:`~cosurg.operators.simulated.SimulatedParticipant` with its delay, intermittent
corrections, signal-dependent noise and tremor. ``reset(seed=s)`` draws, from a
generator seeded with s: a participant (``sample_participants(n_participants, seed)``
with a drawn seed, one of them at random: the study's participant distribution), the
path (one of ``paths``), whether the step disturbance is on (unless ``disturbance`` is
fixed), and the trial seed (the disturbance direction and the participant's noise,
:func:`~cosurg.task.trajectory_follow.trial_seeds`). Each step is one control period of
:func:`~cosurg.task.run_trial` with the agent's alpha.

* **Observation**: ``Box(-1, 1, (8,), float32)``, :func:`cosurg.control.learned.features_into`
  of what the fuzzy logic sees (e_theta, l, d of the last tick), the current alpha, the
  rates of e_theta, l and d, and the time. It is exactly what a ``"learned:FILE"``
  arbitration can compute in the tick, so a trained policy acts the same in a trial.
* **Action**: ``Box(-1, 1, (1,), float32)``; ``action="delta"`` (default):
  alpha <- clip(alpha + a * max_delta_alpha, alpha_min, alpha_max) (0.05 per 10 ms: from
  0 to 1 in 0.2 s); ``action="absolute"``: alpha = (a + 1) / 2, clipped.
* **Reward** per tick, with the weights of the constructor:
  ``-w_error * d_ref_mm * period_s - w_time * period_s - w_smooth * |alpha_k - alpha_{k-1}|
  - w_authority * alpha_k**2 * period_s``,
  where d_ref is the distance [mm] of the measured tool to the reference path. The
  return is minus the study's integrated path error [mm s], minus ``w_time`` times the
  completion time [s], minus ``w_smooth`` times alpha's total variation, minus
  ``w_authority`` times the integral of alpha² [s]: the **authority term**. Shared
  control that takes the operator out is not shared control: without the term, the
  best policy hands the autonomy (which follows the planned path) nearly all the
  authority. With it, authority has a price that grows with alpha: at the defaults
  (``w_authority = w_error = 1``) holding alpha = 1 for a second costs as much as
  1 mm s of path error, alpha = 0.5 a quarter of that, so the autonomy's share has to
  be bought with the path error it saves. What PPO learns with it is measured in
  ``benchmarks/bench_rl.py`` (``--w-authority`` sets the weight).
* **Termination**: success (the tool within ``target_radius_mm`` of the target);
  truncation at ``time_limit_s``.
* **info**: ``alpha``, ``participant``, ``path``, ``disturbance``, ``trial_seed``,
  ``distance_to_path_mm``, ``t_s``, ``success``.

The planned paths of the bundled ``paths`` are learned on first use (about 1-3 s each,
once per process). Pass ``reference_mm`` (and ``planned_mm``) to use one path of your own.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from cosurg.control.arbitration import clip_alpha
from cosurg.control.learned import ACTIONS, N_FEATURES, apply_action, features_into
from cosurg.control.prediction import kernels
from cosurg.errors import ConfigError
from cosurg.operators.simulated import SimulatedParticipant, sample_participants
from cosurg.planning.rollout import plan_from_demonstration
from cosurg.task.config import TaskConfig
from cosurg.task.trajectory_follow import (
    TrajectoryFollowTask,
    TrialRecord,
    bundled_path,
    trial_seeds,
)

FloatArray = NDArray[np.float64]

W_ERROR = 1.0
"""Default weight of the integrated path error [1 / (mm s)]."""
W_TIME = 0.5
"""Default weight of the completion time [1 / s]."""
W_SMOOTH = 0.2
"""Default weight of alpha's total variation."""
W_AUTHORITY = 1.0
"""Default weight of the authority term, the integral of alpha² [1 / s]: with
``w_error = 1``, full authority for 1 s costs as much as 1 mm s of path error."""
MAX_DELTA_ALPHA = 0.05
"""Default largest change of alpha per tick (``action="delta"``)."""


class _AgentArbitration:
    """The controller's arbitration during an episode: returns the agent's alpha."""

    name = "agent"
    rule_index = -1

    def __init__(self, alpha0: float) -> None:
        self.alpha0 = alpha0
        self.next_alpha = alpha0

    def initial_alpha(self) -> float:
        self.next_alpha = self.alpha0
        return self.alpha0

    def update(self, alpha: float, e_deg: float, l_mm: float, d_mm: float) -> float:
        return self.next_alpha


class ArbitrationEnv(gym.Env[np.ndarray, np.ndarray]):
    """The agent sets alpha; a simulated participant operates (see the module docstring).

    Args:
        paths: bundled paths drawn from per episode (ignored with ``reference_mm``).
        disturbance: True/False to fix the step disturbance; None draws it (p = 0.5).
        config: trial settings; ``TaskConfig()`` if omitted (``shared.arbitration``
            gives the initial alpha and its clip).
        n_participants: size of the participant set drawn from per episode.
        action: ``"delta"`` (default) or ``"absolute"``.
        max_delta_alpha: largest change of alpha per tick with ``"delta"``.
        w_error, w_time, w_smooth, w_authority: reward weights (module docstring);
            ``weights`` holds them in this order.
        reference_mm: (M, 3) one reference path [mm] instead of the bundled ones.
        planned_mm: (K, 3) its planned path; learned from it if omitted.
        render_mode: None or ``"rgb_array"`` (the task drawn with matplotlib, as
            ``TrajectoryFollow-v0``'s ``renderer="matplotlib"``).
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(
        self,
        paths: Sequence[int] = (1, 2, 3, 4),
        disturbance: bool | None = None,
        config: TaskConfig | None = None,
        n_participants: int = 5,
        *,
        action: str = "delta",
        max_delta_alpha: float = MAX_DELTA_ALPHA,
        w_error: float = W_ERROR,
        w_time: float = W_TIME,
        w_smooth: float = W_SMOOTH,
        w_authority: float = W_AUTHORITY,
        reference_mm: ArrayLike | None = None,
        planned_mm: ArrayLike | None = None,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            from cosurg.task.env import UnsupportedRenderMode

            raise UnsupportedRenderMode(
                f"ArbitrationEnv render_mode: expected None or one of "
                f"{self.metadata['render_modes']}, got {render_mode!r}"
            )
        if action not in ACTIONS:
            raise ConfigError(f"ArbitrationEnv action: expected one of {ACTIONS}, got {action!r}")
        for name, v in (
            ("max_delta_alpha", max_delta_alpha),
            ("w_error", w_error),
            ("w_time", w_time),
            ("w_smooth", w_smooth),
            ("w_authority", w_authority),
        ):
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"ArbitrationEnv {name}: expected a finite value >= 0, got {v!r}")
        if not max_delta_alpha > 0.0:
            raise ConfigError("ArbitrationEnv max_delta_alpha: expected a value > 0")
        if (
            isinstance(n_participants, bool)
            or not isinstance(n_participants, int)
            or (n_participants < 1)
        ):
            raise ConfigError(
                f"ArbitrationEnv n_participants: expected an integer >= 1, got {n_participants!r}"
            )
        self.config = cfg = config if config is not None else TaskConfig()
        self.action_type = action
        self.max_delta_alpha = float(max_delta_alpha)
        self.weights = (float(w_error), float(w_time), float(w_smooth), float(w_authority))
        self.n_participants = n_participants
        self.render_mode = render_mode
        if reference_mm is None:
            self.paths = tuple(int(p) for p in paths)
            if not self.paths:
                raise ConfigError("ArbitrationEnv paths: expected at least one path")
            for p in self.paths:
                if p not in (1, 2, 3, 4):
                    raise ConfigError(f"ArbitrationEnv paths: expected paths 1..4, got {p!r}")
            self._custom: tuple[FloatArray, FloatArray] | None = None
        else:
            ref = np.asarray(reference_mm, dtype=np.float64)
            plan = (
                plan_from_demonstration(ref, name="reference_mm").plan.smooth_mm
                if planned_mm is None
                else np.asarray(planned_mm, dtype=np.float64)
            )
            self.paths = (0,)
            self._custom = (ref, plan)
        self.disturbance = disturbance
        arb = cfg.shared.arbitration
        self._lo, self._hi = float(arb.alpha_min), float(arb.alpha_max)
        self._alpha0 = clip_alpha(arb.alpha, self._lo, self._hi)
        self._tasks: dict[tuple[int, bool], TrajectoryFollowTask] = {}
        self._geos: dict[int, tuple[FloatArray, FloatArray]] = {}
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(N_FEATURES,), dtype=np.float32)
        self._f = np.zeros(N_FEATURES)
        self.task: TrajectoryFollowTask | None = None
        self.participant: SimulatedParticipant | None = None
        self._info0: dict[str, Any] = {}
        self._view: Any = None
        ws = cfg.workspace
        self._ws_lo, self._ws_hi = np.asarray(ws.lo_mm, float), np.asarray(ws.hi_mm, float)

    # -- episode set-up -------------------------------------------------------------

    def _paths_of(self, path: int) -> tuple[FloatArray, FloatArray]:
        if self._custom is not None:
            return self._custom
        return bundled_path(path)

    def _task(self, path: int, disturbance: bool) -> TrajectoryFollowTask:
        key = (path, disturbance)
        if key not in self._tasks:
            ref, plan = self._paths_of(path)
            # built as "none" (a valid mode); the agent's arbitration replaces it
            task = TrajectoryFollowTask(ref, plan, "none", disturbance, self.config)
            task.controller.arbitration = _AgentArbitration(self._alpha0)
            task.mode = "agent"
            self._tasks[key] = task
            rp = task.reference_path
            self._geos[path] = kernels().make_geo(rp.points, np.zeros_like(rp.points), rp.s_mm)
        return self._tasks[key]

    def _observe(self) -> np.ndarray:
        assert self.task is not None
        task = self.task
        return features_into(
            self._f, float(task.controller.alpha), self._e, self._l, self._d,
            self._e1, self._l1, self._d1, task.time_s, self.config.period_s,
            self.config.time_limit_s,
        ).astype(np.float32)  # fmt: skip

    def _distance(self) -> float:
        assert self.task is not None
        x, y, z = self.task.tool_mm.tolist()
        return float(kernels().closest(x, y, z, self._geo)[0])

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        rng = np.random.default_rng(seed) if seed is not None else self.np_random
        set_seed = int(rng.integers(0, 2**31 - 1))
        who = int(rng.integers(0, self.n_participants))
        path = self.paths[int(rng.integers(0, len(self.paths)))]
        dist = bool(rng.random() < 0.5) if self.disturbance is None else bool(self.disturbance)
        trial_seed = int(rng.integers(0, 2**31 - 1))
        params = sample_participants(
            self.n_participants, set_seed, motion_scale=self.config.motion_scale
        )[who]
        self.task = task = self._task(path, dist)
        self._geo = self._geos[path]
        self.participant = dev = SimulatedParticipant(params)
        _, device_seed = trial_seeds(trial_seed)
        hand0 = dev.reset(
            task.reference_mm, task.start_mm, task.target_mm, self.config.period_s, device_seed
        )
        task.reset(trial_seed, hand0, device_seed)
        if self._view is not None and self._view.env.task is task:
            self._view.new_episode()
        self._e = self._l = self._d = 0.0
        self._e1 = self._l1 = self._d1 = 0.0
        self._info0 = {
            "participant": params.name,
            "participant_set_seed": set_seed,
            "path": path,
            "disturbance": dist,
            "trial_seed": trial_seed,
        }
        return self._observe(), self._info(self._distance())

    def _info(self, d: float) -> dict[str, Any]:
        assert self.task is not None
        return {
            **self._info0,
            "alpha": float(self.task.controller.alpha),
            "distance_to_path_mm": d,
            "t_s": self.task.time_s,
            "success": self.task.success,
        }

    def step(self, action: ArrayLike) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.task is None or self.participant is None:
            raise ConfigError("ArbitrationEnv step: call reset() first")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (1,):
            raise ConfigError(f"action: expected shape (1,), got {np.shape(action)}")
        task, ctrl = self.task, self.task.controller
        old = float(ctrl.alpha)
        new = apply_action(
            old, float(a[0]), self.action_type, self.max_delta_alpha, self._lo, self._hi
        )
        ctrl.arbitration.next_alpha = new  # type: ignore[attr-defined]
        hand = self.participant.read(task.time_s, task.tool_mm)
        task.tick(hand)
        self._e1, self._l1, self._d1 = self._e, self._l, self._d
        self._e, self._l, self._d = float(ctrl.e_deg), float(ctrl.l_mm), float(ctrl.d_mm)
        d = self._distance()
        w_e, w_t, w_s, w_a = self.weights
        dt = self.config.period_s
        reward = -w_e * d * dt - w_t * dt - w_s * abs(new - old) - w_a * new * new * dt
        terminated = task.success
        truncated = task.done and not terminated
        return self._observe(), float(reward), terminated, truncated, self._info(d)

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        """(480, 640, 3) uint8 frame of the trial in ``"rgb_array"``; None otherwise."""
        if self.render_mode is None:
            gym.logger.warn(
                "You are calling render method without specifying any render mode, e.g. "
                f'gym.make("{ARB_ID}", render_mode="rgb_array")'
            )
            return None
        if self.task is None:
            raise ConfigError("ArbitrationEnv render: call reset() first")
        from cosurg.task.env import _MplView

        if self._view is None or self._view.env.task is not self.task:
            if self._view is not None:
                self._view.close()
            self._view = _MplView(_Shown(self), interactive=False)  # type: ignore[arg-type]
            self._view.new_episode()
        self._view.points.append(np.array(self.task.tool_mm))
        return self._view.draw()  # type: ignore[no-any-return]

    def record(self) -> TrialRecord:
        """The per-tick record of the current episode."""
        if self.task is None:
            raise ConfigError("ArbitrationEnv record: call reset() first")
        return self.task.record()

    def close(self) -> None:
        if self._view is not None:
            self._view.close()
            self._view = None
        for task in self._tasks.values():
            task.close()
        self._tasks.clear()
        super().close()


ARB_ID = "cosurg/Arbitration-v0"


class _Shown:
    """What the matplotlib view of :mod:`cosurg.task.env` reads, for this env."""

    def __init__(self, env: ArbitrationEnv) -> None:
        assert env.task is not None
        self.env, self.task, self._lo, self._hi = env, env.task, env._ws_lo, env._ws_hi

    def _info(self) -> dict[str, Any]:
        task = self.task
        return {
            "rule_set": None,
            "t_s": task.time_s,
            "alpha": float(task.controller.alpha),
            "distance_to_path_mm": self.env._distance(),
        }
