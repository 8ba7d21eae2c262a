"""The trajectory-following task as a Gymnasium environment (issue #4 §5).

``gymnasium.make("cosurg/TrajectoryFollow-v0", path=1, disturbance=True, mode="auto",
backend="kinematic")``; the agent plays the operator.

* **Action**: the operator's hand position in the task frame, ``Box(workspace lo,
  workspace hi, (3,), float64)`` [mm], scale already applied (like a simulated
  operator). Out-of-box values are clipped into the box; a NaN coordinate keeps
  the previous hand coordinate (no motion on that axis). With ``disturbance=True``
  the step disturbance is added to it from ``disturbance_t_s`` on.
* **Observation**: a ``Dict`` of three ``(3,)`` float64 positions [mm]:
  ``"tool_mm"``, the measured tool tip; ``"nearest_mm"``, its closest point on the
  reference path; ``"target_mm"``, the target. Bounds are the workspace grown by
  ``OBS_MARGIN_MM`` on every side (the tool's tracking error can leave the box by a
  hair); the tool position is clipped into them.
* **Reward**: ``-distance_mm`` per step, the distance [mm] from the measured tool to
  the reference path (the one the metrics use), so an episode's return is minus
  the integrated path error divided by the period.
* **Termination**: ``terminated`` on success (tool within ``target_radius_mm`` of
  the target), ``truncated`` at ``time_limit_s``.
* **info**: ``alpha``, ``rule`` (0..2 for conservative/moderate/aggressive in ``"auto"``;
  -1 in the other modes and at reset),
  ``rule_set`` (name or None), ``distance_to_path_mm`` (to the reference),
  ``distance_to_planned_mm`` (the controller's d), ``t_s``, ``commanded_mm``, ``success``.
* **Seeding**: ``reset(seed=s)`` draws the disturbance exactly as
  ``run_trial(TrialSpec(..., seed=s))``; ``reset()`` without a seed draws a trial
  seed from ``self.np_random``. Everything else is deterministic.

``path`` selects the bundled demonstration 1..4 (the reference; ``trial=`` is its
deprecated former name, accepted with a warning until the next version); the planned
path is learned from it with exact deep MaxEnt IRL once per process per path (about 1 s).
Pass ``reference_mm=`` and/or ``planned_mm=`` to use your own paths (a reference
without a planned path is learned from too). MuJoCo is imported only for
``backend="mujoco"``. No rendering (``render_mode`` must be None).
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from cosurg.control.fuzzy import RULE_SETS
from cosurg.errors import ConfigError
from cosurg.planning.rollout import plan_from_demonstration
from cosurg.task.trajectory_follow import (
    TaskConfig,
    TrajectoryFollowTask,
    TrialRecord,
    bundled_path,
)

FloatArray = NDArray[np.float64]
Obs = dict[str, FloatArray]

OBS_MARGIN_MM = 10.0
"""How far beyond the workspace the observation box reaches [mm]."""


class TrajectoryFollowEnv(gym.Env[Obs, FloatArray]):
    """The task of Sec. IV-B with the agent as the operator.

    Args:
        path: bundled demonstration 1..4 (ignored when ``reference_mm`` is given).
        disturbance: apply the step disturbance.
        mode: ``"none"``, ``"simple"`` or ``"auto"``.
        backend: robot backend; overrides ``config.backend``.
        config: trial settings; ``TaskConfig()`` if omitted.
        reference_mm: (M, 3) reference path [mm] instead of the bundled one.
        planned_mm: (K, 3) planned path [mm]; learned from the reference if omitted.
        render_mode: must be None.
        trial: deprecated name of ``path``.
    """

    metadata: dict[str, Any] = {"render_modes": []}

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
        trial: int | None = None,
    ) -> None:
        if trial is not None:
            warnings.warn(
                "TrajectoryFollowEnv(trial=...) is deprecated; use path=...",
                DeprecationWarning,
                stacklevel=2,
            )
            path = trial
        if render_mode is not None:
            raise ConfigError(f"render_mode: this environment does not render, got {render_mode!r}")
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
        lo, hi = ws.lo_mm, ws.hi_mm
        self._lo, self._hi = lo, hi
        self.action_space = spaces.Box(lo, hi, shape=(3,), dtype=np.float64)
        olo, ohi = lo - OBS_MARGIN_MM, hi + OBS_MARGIN_MM
        self._olo, self._ohi = olo, ohi
        box = spaces.Box(olo, ohi, shape=(3,), dtype=np.float64)
        self.observation_space = spaces.Dict(  # type: ignore[assignment]
            {"tool_mm": box, "nearest_mm": box, "target_mm": box}
        )
        self._target = np.clip(self.task.target_mm, olo, ohi)
        self._hand = np.array(self.task.start_mm)

    def _observe(self) -> tuple[Obs, float]:
        tool = np.clip(self.task.tool_mm, self._olo, self._ohi)
        c = self.task.reference_path.closest(self.task.tool_mm)
        nearest = np.clip(c.point, self._olo, self._ohi)
        return {"tool_mm": tool, "nearest_mm": nearest, "target_mm": self._target.copy()}, float(
            c.distance_mm
        )

    def _info(self, d: float) -> dict[str, Any]:
        ctrl = self.task.controller
        r = ctrl.rule_index if self.task.n_ticks else -1  # no rule set before the first tick
        return {
            "alpha": float(ctrl.alpha),
            "rule": int(r),
            "rule_set": RULE_SETS[r] if r >= 0 else None,
            "distance_to_path_mm": float(d),
            "distance_to_planned_mm": float(ctrl.d_mm),
            "t_s": self.task.time_s,
            "commanded_mm": np.array(ctrl.tool_position),
            "success": self.task.success,
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Obs, dict[str, Any]]:
        super().reset(seed=seed)
        trial_seed = seed if seed is not None else int(self.np_random.integers(0, 2**63 - 1))
        self._hand[:] = self.task.start_mm
        self.task.reset(trial_seed, self._hand)
        obs, d = self._observe()
        return obs, self._info(d)

    def step(self, action: ArrayLike) -> tuple[Obs, float, bool, bool, dict[str, Any]]:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (3,):
            raise ConfigError(f"action: expected a (3,) hand position [mm], got shape {a.shape}")
        hand = self._hand
        np.copyto(hand, a, where=~np.isnan(a))
        np.clip(hand, self._lo, self._hi, out=hand)
        self.task.tick(hand)
        obs, d = self._observe()
        terminated = self.task.success
        truncated = self.task.done and not terminated
        return obs, -float(d), terminated, truncated, self._info(d)

    def record(self) -> TrialRecord:
        """The per-tick record of the current episode."""
        return self.task.record()

    def close(self) -> None:
        self.task.close()
        super().close()
