"""The shared-control tick: eq. (9) on per-period displacements, Algorithm 2, arbitration.

How we read the paper (Sec. III, eq. 9, Algorithm 2), period k, tool at x_k, hand
(mapped into the task frame) at h_k, all in mm:

1. **Human input.** u_h = h_k - h_{k-1}, the operator's commanded displacement in
   this period. A NaN or infinite hand coordinate is replaced by the last finite
   one (so u_h = 0 on that axis), and coordinates are clipped to +-1e9 mm.
2. **Prediction** (eq. 10-11). The predictor takes h_k and predicts the hand
   positions h^_{k+1..k+m}; the predicted inputs are their differences,
   u^_h(k+i) = h^_{k+i} - h^_{k+i-1} with h^_k = h_k. Non-finite predictions count
   as "no motion".
3. **Algorithm 2.** From x^_0 = x_k, for i = 1..m with the current alpha:
   u_a(i) = step(x^_{i-1}) - x^_{i-1} (one potential-field step, 0.25 mm along F),
   u(i) = alpha u_a(i) + (1 - alpha) u^_h(k+i) (eq. 9), and robot.step(u) is
   x^_i = clip_workspace(x^_{i-1} + u(i)). (The predicted steps are not rate
   limited: the rate limit below is a safety clamp of the real command.)
4. **Fuzzy inputs.** v = x^_m - x_k, the predicted shared-control displacement over
   the horizon; l = |v|. The planned path's movement vector over the same horizon
   is w = c(s + m * step_length_mm) - x_k, where c(s) is the closest point of the
   path to x_k at arc length s (and c is clipped at the end of the path): from the
   tool to where the planned motion will be after m autonomy steps. On the path
   this is the path's own advance; off it, w also points back to the path, so an
   operator who drifts and then moves parallel to the path still shows a direction
   error (atan(d / (m * step)), 39 deg at d = 2 mm) and the aggressive rules can
   take authority, as Sec. III-B intends (measured along the path alone,
   c(s + m * step) - c(s), parallel drift would look error-free). Table I still
   lowers alpha whenever the direction error is small and the predicted step is
   short, in every rule set, so a good operator keeps most of the authority.
   e_theta = angle(v, w) in degrees, in [0, 180]; it is 0 when v or w is shorter
   than 1e-12 mm (no motion has no direction error). d = |x_k - c(s)|. The paper
   does not define w; ``SharedControlConfig.direction_error`` selects the reading:
   ``"lookahead"`` (the default, above), ``"tangent"`` (w = the direction of the
   path's segment at c(s)) or ``"advance"`` (w = c(s + m * step) - c(s), the path's
   own advance, blind to parallel drift).
5. **Arbitration.** The rule set follows d; alpha <- clip(alpha + Delta alpha(e, l),
   alpha_min, alpha_max) in ``"auto"`` (constant in ``"simple"``, 0 in ``"none"``).
6. **Command** (eq. 9). u = alpha u_a(1) + (1 - alpha) u_h with the new alpha; u_a(1)
   is the autonomy step from the tool's current position x_k. Then the safety
   limits: the rate limit keeps |displacement| <= ``max_speed_mm_s * period_s`` and carries the
   remainder over to the next periods (no motion is lost, so a 10 mm hand jump moves
   the tool by about 10 (1 - alpha) mm over a few periods); the carry is capped at
   the workspace diagonal, which is the most it could ever move. Then x_{k+1} is
   clipped to the workspace box, and what the box removes is dropped, with the part
   of the carry that pushes into a wall the tool is on (carrying it would push on the
   wall forever, and cancel the next motion away from it).

So with alpha = 0 the tool follows the hand exactly, and with alpha = 1 it follows
the field. The tick allocates no arrays. With the LMS predictor and a built-in policy
(``none | simple | auto``) the whole tick is one call of a compiled kernel
(:func:`cosurg.control._kernels.step`) on arrays allocated at construction (the
controller's state lives in them); the compiled trial loop
(:mod:`cosurg.task._trial_kernel`) calls the same kernel. Steps 2-4
(:func:`~cosurg.control._kernels.horizon`: the LMS update and prediction, the m field
steps in the direct form ``p_i - p`` with every guard of :class:`PotentialField`, the
closest point and the fuzzy inputs) agree with ``PotentialField.step``,
``Polyline.closest`` and ``LMSPredictor`` to rounding; step 5 runs Table I's exact
inference on the engine's own tables, bit for bit as
:meth:`~cosurg.control.fuzzy.MamdaniEngine.delta_alpha_scalar`. Another predictor is
called from Python before the horizon kernel, another policy (``learned:FILE``, an
agent's) between it and the command kernel. numba is imported when the first
controller is constructed, and the kernels are compiled (or loaded from their cache)
on the first :meth:`SharedController.step`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosurg.control.arbitration import Arbitration, ArbitrationConfig, clip_alpha, make_arbitration
from cosurg.control.fuzzy import RULE_SETS, engine
from cosurg.control.prediction import LMSPredictor, Predictor, kernels
from cosurg.errors import ConfigError
from cosurg.planning.potential_field import FAR_MM, PotentialField
from cosurg.validate import as_point_mm
from cosurg.workspace import Workspace

FloatArray = NDArray[np.float64]

DIRECTION_ERRORS: tuple[str, ...] = ("lookahead", "tangent", "advance")
"""Readings of the direction error's path vector w (the kernel's ``direction`` index)."""


@dataclass(frozen=True)
class SharedControlConfig:
    """Settings of the shared-control tick.

    Attributes:
        arbitration: mode (``"none" | "simple" | "auto"``) and its parameters. In a
            :class:`~cosurg.task.TaskConfig`, each trial's own mode replaces ``mode``.
        horizon: m, the number of periods predicted by Algorithm 2.
        max_speed_mm_s: rate limit of the tool command [mm/s]; per period it is
            ``max_speed_mm_s * period_s`` (1 mm per 10 ms: four autonomy steps, above
            the hand speeds of this task), and the remainder carries over.
        direction_error: the path vector w the direction error is measured against,
            one of :data:`DIRECTION_ERRORS` (see the module docstring, step 4).
    """

    arbitration: ArbitrationConfig = field(default_factory=ArbitrationConfig)
    horizon: int = 10
    max_speed_mm_s: float = 100.0
    direction_error: str = "lookahead"

    def __post_init__(self) -> None:
        if not (
            isinstance(self.horizon, int)
            and not isinstance(self.horizon, bool)
            and self.horizon >= 1
        ):
            raise ConfigError(f"shared horizon: expected an integer >= 1, got {self.horizon!r}")
        v = self.max_speed_mm_s
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0.0):
            raise ConfigError(f"shared max_speed_mm_s: expected a finite value > 0, got {v!r}")
        if self.direction_error not in DIRECTION_ERRORS:
            raise ConfigError(
                f"shared direction_error: expected one of {DIRECTION_ERRORS}, "
                f"got {self.direction_error!r}"
            )


def blend(alpha: ArrayLike, u_a: ArrayLike, u_h: ArrayLike) -> FloatArray:
    """eq. (9): u = alpha u_a + (1 - alpha) u_h. Shapes broadcast; (..., 3) [mm]."""
    a = np.asarray(alpha, dtype=np.float64)[..., None]
    return a * np.asarray(u_a, dtype=np.float64) + (1.0 - a) * np.asarray(u_h, dtype=np.float64)


def _finite3(
    p: Sequence[float] | FloatArray, fallback: tuple[float, float, float]
) -> tuple[float, float, float]:
    """Three floats, each NaN/inf replaced by the fallback and clipped to +-FAR_MM."""
    x, y, z = (float(v) for v in (p.tolist() if isinstance(p, np.ndarray) else p))
    fx, fy, fz = fallback
    x = x if -FAR_MM <= x <= FAR_MM else (fx if x != x else math.copysign(FAR_MM, x))
    y = y if -FAR_MM <= y <= FAR_MM else (fy if y != y else math.copysign(FAR_MM, y))
    z = z if -FAR_MM <= z <= FAR_MM else (fz if z != z else math.copysign(FAR_MM, z))
    return x, y, z


class SharedController:
    """Shared control of one tool along one planned path (the per-period tick).

    Args:
        potential_field: the autonomy; its path is the planned path.
        config: tick settings; the defaults if omitted.
        predictor: human-motion predictor; ``LMSPredictor()`` if omitted.
        period_s: control period [s] (sets the rate limit per period).
        workspace: the box the tool is kept in [mm]; ``Workspace()`` if omitted.

    The controller starts reset with tool and hand at the first path point; call
    :meth:`reset` to start elsewhere.

    Recorded after each :meth:`step` (arrays are read-only views of buffers that the
    next step overwrites: copy what you keep):
        alpha: dominance factor used for the command, in [0, 1].
        rule_index, rule_set: fuzzy rule set of the tick (``"auto"`` only).
        e_deg, l_mm, d_mm, s_mm: e_theta [deg], l [mm], d [mm], and the arc length of
            the tool's closest path point [mm], at the start of the tick.
        tool_position: (3,) commanded tool position x_{k+1} [mm].
        u_a: (3,) autonomy step from x_k [mm]; u_h: (3,) hand displacement [mm];
        u: (3,) displacement applied, x_{k+1} - x_k, after the safety limits [mm].
        predicted_positions: (m, 3) Algorithm 2 positions x^_{k+1..k+m} [mm].
        predicted_hand: (m, 3) predicted hand positions h^_{k+1..k+m} [mm].
        planned_vector: (3,) the path's movement vector w over the horizon [mm].
    """

    def __init__(
        self,
        potential_field: PotentialField,
        config: SharedControlConfig | None = None,
        predictor: Predictor | None = None,
        *,
        period_s: float = 0.01,
        workspace: Workspace | None = None,
    ) -> None:
        self.config = config = config if config is not None else SharedControlConfig()
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ConfigError(f"shared control period_s: expected a value > 0 s, got {period_s}")
        ws = workspace if workspace is not None else Workspace()
        self.workspace = ws
        self.field = potential_field
        self.path = potential_field.path
        self.predictor: Predictor = predictor if predictor is not None else LMSPredictor()
        self._arbitration = make_arbitration(config.arbitration)
        m = config.horizon
        self._lo = tuple(float(v) for v in ws.lo)
        self._hi = tuple(float(v) for v in ws.hi)
        self._carry_max = float(np.linalg.norm(ws.size_mm))
        self._max_step = float(config.max_speed_mm_s) * float(period_s)
        """Rate limit per period [mm]."""
        self._pred_hand = np.zeros((m, 3))
        self._pred_tool = np.zeros((m, 3))
        self._vec = np.zeros((5, 3))  # rows: tool, u_a, u_h, u, planned vector w
        self._hand_in = [0.0, 0.0, 0.0]
        k = kernels()
        pf = potential_field
        self._geo = k.make_geo(self.path.points, pf.directions, self.path.s_mm)
        pred = self.predictor
        # The kernel runs LMSPredictor's update and prediction on its state arrays (not
        # for subclasses, which may override them).
        self._fused = type(pred) is LMSPredictor
        par = k.make_params(
            k_att1=pf.k_att1,
            k_att2=pf.k_att2 * pf.spacing_mm,
            k_acc=pf.k_acc,
            step_mm=pf.step_length_mm,
            eps2_mm2=pf.eps_mm**2,
            tail=pf.tail,
            target=pf.target,
            lo=self._lo,
            hi=self._hi,
            lookahead_mm=m * pf.step_length_mm,
            direction=DIRECTION_ERRORS.index(config.direction_error),
            max_step=self._max_step,
            carry_max=self._carry_max,
        )
        arb = config.arbitration
        self._builtin = self._arbitration if arb.mode in ("none", "simple", "auto") else None
        self._fz = np.zeros((1, k.F_HEADER))
        if arb.mode in ("none", "simple", "auto"):
            par[0]["arb"] = ("none", "simple", "auto").index(arb.mode)
            par[0]["alpha_const"] = clip_alpha(arb.alpha)
            par[0]["alpha_lo"], par[0]["alpha_hi"] = arb.alpha_min, arb.alpha_max
            par[0]["t1"], par[0]["t2"] = arb.thresholds_mm
            if arb.mode == "auto":
                self._fz = k.fuzzy_tables(engine(arb.fuzzy))
        self._cs = np.zeros(k.C_SIZE)
        if isinstance(pred, LMSPredictor) and self._fused:
            par[0]["use_lms"], par[0]["mu"], par[0]["lms_eps"] = True, pred.mu, pred.eps
            par[0]["normalised"] = pred.variant != "plain"
            par[0]["increments"] = pred.variant == "increment_nlms"
            lms: tuple[np.ndarray, ...] = tuple(pred.state)
        else:  # placeholders of the same types
            lms = (np.zeros((3, 1)), np.zeros((3, 1)), np.zeros(3), np.zeros(1, np.int64))
            lms = (*lms, np.zeros((3, 1)))
        self._par = par  # also read by tests/control/test_kernels.py
        self._kernel_args = (self._geo, par, *lms, self._pred_hand, self._pred_tool, self._vec)
        self._step_args = (*self._kernel_args, self._fz, self._cs)
        views = [a.view() for a in (self._pred_tool, self._pred_hand, *self._vec)]
        for a in views:
            a.flags.writeable = False
        (
            self.predicted_positions,
            self.predicted_hand,
            self.tool_position,
            self.u_a,
            self.u_h,
            self.u,
            self.planned_vector,
        ) = views
        start = self.path.points[0]
        self.reset(start, start)

    # -- state ------------------------------------------------------------------

    def reset(self, tool_position: ArrayLike, hand_position: ArrayLike) -> None:
        """Start a trial: tool at ``tool_position`` (clipped to the workspace), hand at
        ``hand_position``, alpha at its initial value, the predictor fed the hand.

        Raises:
            DataError: if either position is not a finite (3,) [mm].
        """
        tool = as_point_mm(tool_position, "shared control reset tool_position")
        hand = as_point_mm(hand_position, "shared control reset hand_position")
        x, y, z = self._clip_ws(*tool.tolist())
        h = _finite3(hand, (0.0, 0.0, 0.0))
        cs = self._cs
        cs[:] = 0.0
        cs[0:3] = x, y, z
        cs[3:6] = h
        self.alpha = self._arbitration.initial_alpha()
        cs[14] = self._arbitration.rule_index
        self.predictor.reset()
        self.predictor.update(list(h))
        self._vec[:] = 0.0
        self._vec[0] = (x, y, z)
        self._pred_hand[:] = h
        self._pred_tool[:] = (x, y, z)
        cs[12] = float(kernels().closest(x, y, z, self._geo)[0])
        self.t = math.nan
        """Time passed to the last :meth:`step` [s] (recorded, not used)."""

    @property
    def arbitration(self) -> Arbitration:
        """The arbitration policy; the built-in ones run compiled inside the tick. Setting
        another policy (e.g. an agent's) runs its ``update`` from Python each tick."""
        return self._arbitration

    @arbitration.setter
    def arbitration(self, policy: Arbitration) -> None:
        self._arbitration = policy
        self._builtin = None
        self._par[0]["lean"] = False

    @property
    def outcome_only(self) -> bool:
        """Whether the tick skips what a built-in "none" or "simple" never reads:
        Algorithm 2's predicted track and the fuzzy inputs (``predicted_positions``,
        ``planned_vector``, e, l, d and s are then NaN), and with "none" u_a (NaN: it
        enters the command times alpha = 0). The command, alpha and the predicted
        hand are unchanged, bit for bit. Off by default; summary-only studies
        set it (about 10x less work per tick in those modes)."""
        return bool(self._par[0]["lean"])

    @outcome_only.setter
    def outcome_only(self, on: bool) -> None:
        self._par[0]["lean"] = bool(on) and self._builtin is not None

    @property
    def compiled(self) -> bool:
        """Whether the whole tick runs compiled (the LMS predictor and a built-in policy):
        then the compiled trial loop can run it (:mod:`cosurg.task._trial_kernel`)."""
        return self._fused and self._builtin is not None

    @property
    def alpha(self) -> float:
        """Dominance factor of the last tick's command, in [0, 1]."""
        return float(self._cs[9])

    @alpha.setter
    def alpha(self, value: float) -> None:
        self._cs[9] = value

    @property
    def e_deg(self) -> float:
        """Direction error e_theta of the last tick [deg]."""
        return float(self._cs[10])

    @property
    def l_mm(self) -> float:
        """Predicted step length l of the last tick [mm]."""
        return float(self._cs[11])

    @property
    def d_mm(self) -> float:
        """Distance of the tool to the path at the start of the last tick [mm]."""
        return float(self._cs[12])

    @property
    def s_mm(self) -> float:
        """Arc length of the tool's closest path point at the start of the last tick [mm]."""
        return float(self._cs[13])

    @property
    def rule_index(self) -> int:
        """Rule set of the last tick as an index into ``RULE_SETS``; -1 unless ``"auto"``."""
        return int(self._cs[14]) if self._builtin is not None else self._arbitration.rule_index

    @property
    def rule_set(self) -> str | None:
        """Name of the rule set of the last tick; None unless ``"auto"``."""
        i = self.rule_index
        return RULE_SETS[i] if i >= 0 else None

    def _clip_ws(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        (lx, ly, lz), (hx, hy, hz) = self._lo, self._hi
        x = lx if not x >= lx else hx if x > hx else x  # NaN -> lower corner (never reached)
        y = ly if not y >= ly else hy if y > hy else y
        z = lz if not z >= lz else hz if z > hz else z
        return x, y, z

    # -- the tick -----------------------------------------------------------------

    def hold(self, t: float = math.nan) -> FloatArray:
        """A held period (device dropout, bad sample, e-stop): the tool stays where it is.

        No prediction, arbitration or autonomy step is taken, the hand is ignored, and
        the rate limit's carry is dropped, so nothing queued before the hold moves the
        tool after it. The next :meth:`step` measures u_h from the last hand position
        seen before the hold: a live device re-anchors its clutch so that it does not jump.

        Returns:
            (3,) the tool position [mm], unchanged (:attr:`tool_position`).
        """
        self.t = t
        self._cs[6:9] = 0.0  # the carry
        v = self._vec
        for row in (1, 2, 3):  # u_a, u_h, u
            v[row, 0] = v[row, 1] = v[row, 2] = 0.0
        return self.tool_position

    def step(self, human_position: Sequence[float] | FloatArray, t: float = math.nan) -> FloatArray:
        """One control period: predict, arbitrate, command.

        Args:
            human_position: (3,) mapped hand position this period [mm].
            t: time [s], recorded as :attr:`t`.

        Returns:
            (3,) new tool position [mm], a read-only view (:attr:`tool_position`).
        """
        self.t = t
        x, y, z = (human_position.tolist() if isinstance(human_position, np.ndarray)
                   else human_position)  # fmt: skip
        k = kernels()
        if self.compiled:  # steps 1-6 in one call
            k.step(*self._step_args, float(x), float(y), float(z))
            return self.tool_position
        cs = self._cs
        hx, hy, hz, uhx, uhy, uhz = k.hand_input(cs, float(x), float(y), float(z))
        if not self._fused:
            hin = self._hand_in
            hin[0], hin[1], hin[2] = hx, hy, hz
            self.predictor.update(hin)
            self.predictor.predict_into(self._pred_hand)
        x0, y0, z0 = float(cs[0]), float(cs[1]), float(cs[2])
        e, l, d, s, uax0, uay0, uaz0 = k.horizon(
            *self._kernel_args, hx, hy, hz, float(cs[9]), x0, y0, z0
        )
        if self._builtin is not None:
            alpha, rule = k.arbitrate(self._par, self._fz, float(cs[9]), e, l, d)
        else:
            alpha, rule = self._arbitration.update(float(cs[9]), e, l, d), -1
        k.command(self._par, cs, self._vec, float(alpha), uhx, uhy, uhz, uax0, uay0, uaz0)
        cs[10], cs[11], cs[12], cs[13], cs[14] = e, l, d, s, rule  # no temporary array
        return self.tool_position
