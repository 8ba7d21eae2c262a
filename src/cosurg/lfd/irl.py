"""Maximum-entropy IRL on the grid MDP: linear (Ziebart et al. 2008, the paper's
baseline [12]) and deep (Wulfmeier et al. 2016, eq. (1)-(5), Algorithm 1).

Both maximise the demonstration log-likelihood by gradient ascent on
``dL/dr = mu_D - E[mu]`` (eq. (4)) with weight decay (eq. (3)), with Adam.
They differ only in the reward model: a table theta (S,) projected onto
[-1, 1] (linear in the one-hot features), or the 16-8-1 tanh net.

The entropy pitfall, and our fix. With a reward g in [-1, 1] and 26 actions,
every step is worth up to 1 + log 26 = 4.26 nats to a soft-optimal agent, so
wandering beats finishing and soft values diverge at gamma = 1. We add a step
cost: the reward used by the MDP is ``r = beta * g - c`` with
``c = beta + log|A| + margin``, so every step, even with all its entropy, costs
at least ``margin`` nats. This is the one option of the four that makes the soft
values finite for *every* parameter value at gamma = 1, without a horizon that
would cut long demonstrations or a goal reward that would need tuning against
the path length.

Detours: the reward scale from the demonstration. A demonstrated cell costs at
best ``kappa = log|A| + margin`` nats a step, an undemonstrated one
``kappa + 2 beta``. A route that is longer than the straight line (a helix, a
U-turn, an S) passes cells i and j that are ``d`` moves apart but ``j - i`` cells
apart along it; the shortcut between them is cheaper than the demonstration
unless ``beta > kappa (j - i - d) / (2 (d - 1))``. With a fixed beta = 5 every
route with a length/distance ratio above ~2.5 was cut (measured: demo match
0.05-0.3 on helices of 1-2 turns, U-turns, spirals). ``reward_scale="auto"`` (the
default) takes ``beta = max(5, 2 kappa max_ij(...))`` from the demonstration
(:func:`resolve_reward_scale`; factor 1 failed on 4 of 6 detours, the soft-optimal
agent also gains the entropy of the wide shortcut; 1.5 passed all). Straight-ish
demonstrations (the bundled ones) keep beta = 5.

Deep IRL on detours: the path-length direction. On a detour the demonstration is
longer than the soft-optimal paths, so ``sum(mu_D - E[mu]) > 0``: that component
of the gradient moves every reward up together, and the net's tanh saturates at
g = +1 everywhere within ~10 updates, after which nothing is learnt (measured on
a U-turn: every reward 1.0, match 0.09, for any beta). The constant reward is the
path-length feature, which the fixed step cost already sets, so the exact deep
run projects it out: ``dL/dr - mean(dL/dr)`` (``project_length``), an orthogonal
projection in reward space that leaves a cell visited once by both the
demonstration and E[mu] with no gradient. The earlier fix scaled E[mu] up to the
demonstration's length instead (an oblique projection along E[mu]); that makes
every cell the short soft-optimal path shares with the demonstration (its start,
its end, the part already followed) look visited 1.5-4 times, and pushes those
demonstrated cells down. Measured on the 1.5-turn spiral (beta 94, 34 cells, E[mu]
3.8x shorter at first): the start and end cells and the followed parts got a
gradient of -1.1 to -2.8 beta every update, went to g = -1, and the greedy path
swung between 0.2 and 0.56 match for 80 updates; with the projection it matches
all 34 cells after 11 updates. (The sampled estimator compares visitation
*distributions* for its own reason, see there.) The linear baseline keeps
Ziebart's unscaled gradient: its clipped table cannot saturate that way, and it
stays the paper's comparison; both share the step cost and the automatic beta.

Deep IRL at the tanh's bound: the inward slope. The shared layers (W2, W3, b3)
take their gradient from every cell at once, and Adam moves them at its full step
as long as the sign of that sum holds. Early on, the direction that lowers the
~10^4 undemonstrated cells also lowers the demonstrated cells whose random hidden
features point the same way; within ~5 updates some reach the bound (in float32,
g = -1 exactly once z < -9), the slope ``1 - g**2`` is 0 there, and their own
gradient, positive throughout, reaches no parameter. Their counterweight gone, the
shared layers go on: measured on a 40 mm U-turn with an approach from another
start (seed 1), the tanh's input z of the cut cells fell to -22..-32 in 40 updates,
the first demonstration matched 0.09; on the issue's 25 mm U-turn with an approach
15 mm away (seed 0), 0.12. The exact deep run therefore passes a gradient that
points back inside (``dg * g < 0``) through the tanh with slope 1
(``inward_slope``, :func:`cosurg.lfd.reward_net.backward`): a cell at the bound
learns as fast as one at g = 0, while a push further out still meets the slope
``1 - g**2``. It is the counterpart of the linear table's clip, which moves a
clipped theta inward at the full step and not outward; the update is no longer the
exact gradient, but has its sign on every cell. Measured on generated families of
2-3 demonstrations from different starts (:func:`cosurg.demos.shapes.joint`; three
sets of 8-10 routes, 22 shapes, 2-3 seeds: 120 runs): 28 failed without it (worst
match 0.09-0.94), 2 with it (0.91, 0.94: a greedy choice that flips at a junction,
next paragraph), none with it and the best checked reward (which alone left 6 of
the first 48); linear IRL failed none of 52.

Exact runs stop early when the greedy path has been the same, reached the target
and matched ``stop_match`` of the demonstrated cells for ``patience`` updates, and
return the reward they checked (not the one after the last update: with several
demonstrations that one cut a demonstration, match 0.24 after a stop at 1.0). A run
that does not stop returns the checked reward whose greedy paths were best (all
reached, then the highest worst match; the latest of equals): where demonstrations
meet, the greedy path of one of them can flip between two equally short ways into
the junction every few updates (measured: match 0.51 <-> 0.96 for 60 updates on a
2-turn helix with three starts) while E[mu] matches mu_D; the soft policy splits
there and the greedy one follows whichever is ahead. :meth:`IRLConfig.paper` is the
earlier formulation (beta = 5, 40 updates, Adam 0.05, no early stop, no projection,
no inward slope) that the paper's rows are measured with. The soft values and E[mu]
come from the compiled Gauss-Seidel solver (:class:`~cosurg.lfd.soft_vi.ExactSolver`);
``solver="numpy"`` is the reference.

Failure modes left. (1) Parts of a route that come within one cell of each other
(``d = 1`` with ``j - i > 1``): no beta helps, the greedy path jumps across; at
22^3 keep non-adjacent parts of a demonstration > 2 cells (~9 mm) apart or use a
finer ``--grid``. Self-crossing loops are cut by :func:`~cosurg.lfd.mdp.discretise`
for the same reason: a state is a cell, so a policy cannot pass one twice.
(2) Several demonstrations (:func:`cosurg.lfd.learn_joint`) whose routes run one
cell apart, cross, or disagree: the mean visitation is learnt, and a greedy path
mixes them or follows one of them. Measured with approaches that merge at a
grazing angle (one cell beside the route for 3 cells): linear IRL failed 4 of 16
(match 0.82-0.94, the greedy path swaps between the two parallel rows);
:func:`~cosurg.demos.shapes.joint` keeps its approaches out of that case (a 45
degree cone about the junction). (3) Deep runs take more updates than linear ones:
on those families a median of 16-21 and up to the limit (80), linear 14-16 and at
most 22; 0.4-3 s CPU a run.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosurg.errors import ConfigError
from cosurg.lfd import reward_net
from cosurg.lfd.evaluate import demo_match, paper_return
from cosurg.lfd.history import IRLHistory
from cosurg.lfd.mdp import GridMDP, greedy_rollout
from cosurg.lfd.qlearning import QLearner, QLearningConfig
from cosurg.lfd.soft_vi import (
    ExactSolver,
    VisitationSolver,
    count_matrix,
    soft_policy,
    soft_value_iteration,
)

Algo = Literal["deep", "linear"]
Estimator = Literal["exact", "sampled"]
Solver = Literal["compiled", "numpy"]
ALGOS: tuple[Algo, ...] = ("deep", "linear")
ESTIMATORS: tuple[Estimator, ...] = ("exact", "sampled")
SOLVERS: tuple[Solver, ...] = ("compiled", "numpy")
Progress = Callable[[int, int], None]

AUTO_MIN_SCALE = 5.0
"""Smallest beta of ``reward_scale="auto"``: the fixed scale of the paper's rows."""


@dataclass(frozen=True)
class IRLConfig:
    """Configuration of one IRL run.

    Attributes:
        estimator: ``exact`` (soft VI + forward pass) or ``sampled`` (Algorithm 1).
        solver: ``exact``: ``compiled`` (:class:`~cosurg.lfd.soft_vi.ExactSolver`) or
            ``numpy``, the slower reference (the same fixed points to the tolerance).
        iterations: reward updates for ``exact``.
        episodes: Q-learning episodes for ``sampled``; the reward is updated every
            ``update_every`` episodes.
        learning_rate: Adam step size on the reward parameters; None: 0.1 for
            ``exact`` (issue 10), 0.05 for ``sampled`` (the step size the paper's
            Fig. 6 rows were measured with, kept so that they do not move).
        weight_decay: lambda of the Gaussian prior log P(theta) (eq. (2)-(3)).
        reward_scale: beta, see the module docstring; ``"auto"`` chooses it from
            the demonstration (:func:`resolve_reward_scale`).
        detour_safety: factor on the smallest beta a detour needs (``"auto"``).
        patience: ``exact``: stop once the greedy path has stayed the same, reached
            the target and matched at least ``stop_match`` of the demonstrated cells
            for this many updates in a row; 0 runs all ``iterations``.
        stop_match: see ``patience``.
        project_length: deep, ``exact``: take the path-length component (the mean)
            out of the reward gradient (see the module docstring); linear never does.
        inward_slope: deep, ``exact``: a gradient that pushes a reward back from the
            tanh's bound passes the tanh with slope 1 (see the module docstring).
        step_margin: margin of the step cost [nats], see the module docstring.
        gamma: discount of the soft value iteration (``exact``).
        rollout_steps: step limit of greedy rollouts [moves].
    """

    estimator: Estimator = "exact"
    solver: Solver = "compiled"
    iterations: int = 80
    episodes: int = 1000
    update_every: int = 10
    learning_rate: float | None = None
    weight_decay: float = 1e-4
    reward_scale: float | Literal["auto"] = "auto"
    detour_safety: float = 2.0
    patience: int = 5
    stop_match: float = 0.95
    project_length: bool = True
    inward_slope: bool = True
    step_margin: float = 1.0
    gamma: float = 1.0
    rollout_steps: int = 200
    qlearning: QLearningConfig = field(default_factory=QLearningConfig)

    def __post_init__(self) -> None:
        if self.estimator not in ESTIMATORS:
            raise ConfigError(f"estimator: {self.estimator!r}; expected one of {ESTIMATORS}")
        if self.solver not in SOLVERS:
            raise ConfigError(f"solver: {self.solver!r}; expected one of {SOLVERS}")
        for name in ("iterations", "episodes", "update_every", "rollout_steps"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name}: {getattr(self, name)}; expected >= 1")
        if self.patience < 0 or not 0.0 <= self.stop_match <= 1.0:
            raise ConfigError(
                f"patience: {self.patience}, stop_match: {self.stop_match}; "
                "expected patience >= 0 and 0 <= stop_match <= 1"
            )
        if self.learning_rate is not None and not self.learning_rate > 0:
            raise ConfigError(f"learning_rate: {self.learning_rate}; expected > 0 or None")
        if not 0.0 < self.gamma <= 1.0:
            raise ConfigError(f"gamma: {self.gamma}; expected 0 < gamma <= 1")
        if self.reward_scale != "auto" and not (
            isinstance(self.reward_scale, int | float) and self.reward_scale > 0
        ):
            raise ConfigError(f"reward_scale: {self.reward_scale!r}; expected > 0 or 'auto'")
        if not self.step_margin > 0 or not self.detour_safety > 0:
            raise ConfigError("step_margin and detour_safety must be > 0")

    @property
    def step_size(self) -> float:
        """The Adam step size of the run (``learning_rate`` resolved)."""
        if self.learning_rate is not None:
            return float(self.learning_rate)
        return 0.1 if self.estimator == "exact" else 0.05

    def to_dict(self) -> dict[str, object]:
        return asdict(self)

    @classmethod
    def paper(cls, **changes: object) -> IRLConfig:
        """The formulation of the paper's rows (Fig. 6, Sec. V-A success rates) as first
        measured here: fixed beta = 5, 40 iterations, Adam step 0.05, no early stop,
        Ziebart's unscaled gradient for both algorithms (use with the 22^3 grid)."""
        base = cls(
            reward_scale=AUTO_MIN_SCALE,
            iterations=40,
            learning_rate=0.05,
            patience=0,
            project_length=False,
            inward_slope=False,
        )
        return replace(base, **changes)  # type: ignore[arg-type]


@dataclass(frozen=True, eq=False)
class IRLResult:
    """Outputs of a run.

    Attributes:
        reward: (S,) learned reward g in [-1, 1] (reshape to ``grid.shape`` for 22^3).
        mdp_reward: (S,) the reward the MDP used, ``beta * g - c``.
        q: (S, A) Q-table; the greedy policy is ``q.argmax(1)``.
        history: one row per update: eq. (12) return, gradient norm, time, demo
            match and whether the greedy path reaches the target.
        path: greedy cell path from the (first) demonstration's start.
        reward_scale: beta used (``IRLConfig.reward_scale`` resolved).
    """

    algo: Algo
    estimator: Estimator
    reward: NDArray[np.float32]
    mdp_reward: NDArray[np.float32]
    q: NDArray[np.floating]
    history: IRLHistory
    path: NDArray[np.int64]
    reached_target: bool
    wall_s: float
    reward_scale: float = AUTO_MIN_SCALE

    @property
    def policy(self) -> NDArray[np.int64]:
        """(S,) greedy action of each state."""
        return np.argmax(self.q, axis=1)


class _RewardModel:
    def values(self) -> NDArray[np.float32]:
        raise NotImplementedError

    def ascend(self, d_g: NDArray[np.float32]) -> float:
        raise NotImplementedError


class _LinearReward(_RewardModel):
    """g = clip(theta, -1, 1): linear in one-hot features, bounded like the net."""

    def __init__(self, n_states: int, lr: float, weight_decay: float):
        self.theta = {"theta": np.zeros(n_states, np.float32)}
        self.opt = reward_net.Adam(self.theta, lr)
        self.wd = weight_decay

    def values(self) -> NDArray[np.float32]:
        return self.theta["theta"]

    def ascend(self, d_g: NDArray[np.float32]) -> float:
        th = self.theta["theta"]
        grad = {"theta": (d_g - self.wd * th).astype(np.float32)}
        self.opt.ascend(self.theta, grad)
        np.clip(th, -1.0, 1.0, out=th)
        return float(np.linalg.norm(grad["theta"]))


class _NetReward(_RewardModel):
    def __init__(
        self,
        n_states: int,
        lr: float,
        weight_decay: float,
        rng: np.random.Generator,
        inward: bool = False,
    ):
        self.params = reward_net.init_params(n_states, rng)
        self.opt = reward_net.Adam(self.params, lr)
        self.wd = weight_decay
        self.inward = inward
        self._g, self._cache = reward_net.forward(self.params)

    def values(self) -> NDArray[np.float32]:
        return self._g

    def ascend(self, d_g: NDArray[np.float32]) -> float:
        grads = reward_net.backward(self.params, self._cache, d_g, inward=self.inward)
        for k in grads:
            grads[k] = grads[k] - self.wd * self.params[k]
        self.opt.ascend(self.params, grads)
        self._g, self._cache = reward_net.forward(self.params)
        return float(np.sqrt(sum(float(np.sum(g * g)) for g in grads.values())))


class _MaxEntBase:
    algo: Algo
    projects_length: bool = False  # may project the length out of the gradient (exact)

    def __init__(self, mdp: GridMDP, config: IRLConfig | None = None, seed: int = 0):
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ConfigError(f"seed: {seed!r}; expected an integer >= 0")
        self.mdp = mdp
        self.config = config or IRLConfig()
        self.seed = seed

    def _model(self, rng: np.random.Generator) -> _RewardModel:
        raise NotImplementedError

    def fit(
        self,
        demo_states: NDArray[np.int64] | Sequence[NDArray[np.int64]],
        progress: Progress | None = None,
    ) -> IRLResult:
        """Learn from the cell path of one demonstration, or of several (a list).

        Several demonstrations share one target (their last cell); the demonstrated
        visitation is their mean, and the expected one starts from the mean of their
        start cells (MaxEnt IRL with several trajectories). The history's return,
        match and ``reached`` are those of the worst demonstration (lowest match).

        Args:
            demo_states: (T,) states (see :func:`cosurg.lfd.mdp.discretise`), or a
                list of them.
        """
        demos = _as_demos(demo_states)
        cfg, mdp = self.config, self.mdp
        rng = np.random.default_rng(self.seed)
        model = self._model(rng)
        starts = [int(d[0]) for d in demos]
        target = int(demos[0][-1])
        mu_d = np.mean([np.bincount(d, minlength=mdp.n_states) for d in demos], axis=0)
        scale = resolve_reward_scale(mdp, demos, cfg)
        cost = scale + np.log(mdp.n_actions) + cfg.step_margin
        beta = np.float32(scale)

        def mdp_reward(g: NDArray[np.float32] | None = None) -> NDArray[np.float32]:
            g = model.values() if g is None else g
            return (beta * g - np.float32(cost)).astype(np.float32)

        kept: NDArray[np.float32] | None = None  # the reward an early stop returns

        rows: list[tuple[float, ...]] = []

        paths: list[list[int]] = []  # greedy paths of the last row, one per demonstration

        def row(i: int, q: NDArray[np.floating], gnorm: float) -> tuple[float, ...]:
            worst: tuple[float, float, bool] | None = None
            paths.clear()
            for s0, demo in zip(starts, demos, strict=True):
                path, reached = greedy_rollout(mdp.next_state, q, s0, target, cfg.rollout_steps)
                paths.append(path.tolist())
                m = demo_match(path, demo)
                if worst is None or (m, reached) < (worst[1], worst[2]):
                    worst = (paper_return(path, demo), m, reached)
            assert worst is not None
            return (i, worst[0], gnorm, time.perf_counter() - t0, worst[1], float(worst[2]))

        t0 = time.perf_counter()
        if cfg.estimator == "exact":
            exact = _exact_solver(cfg.solver, mdp.next_state, target, cfg.gamma)
            d0 = np.bincount(starts, minlength=mdp.n_states) / len(starts)
            q: NDArray[np.floating] = np.zeros((mdp.n_states, mdp.n_actions))
            same, last = 0, None
            best: tuple[tuple[float, float], NDArray[np.float32]] | None = None
            for it in range(1, cfg.iterations + 1):
                checked = model.values().copy()
                q, mu = exact.step(mdp_reward(checked), d0)
                d_r = mu_d - mu  # dL/dr, eq. (4)
                if self.projects_length and cfg.project_length:
                    # The constant-reward direction is the path length, which the
                    # fixed step cost sets: project it out (see the module docstring).
                    d_r = d_r - d_r.mean()
                gnorm = model.ascend((beta * d_r).astype(np.float32))
                rows.append(row(it, q, gnorm))
                if progress:
                    progress(it, cfg.iterations)
                # Early stop: the greedy paths (of the reward before this update) have
                # stayed the same, reached the target and matched the demonstrations
                # for `patience` updates in a row.
                fit = rows[-1][5] > 0 and rows[-1][4] >= cfg.stop_match
                if best is None or (rows[-1][5], rows[-1][4]) >= best[0]:
                    best = ((rows[-1][5], rows[-1][4]), checked)
                same = same + 1 if fit and paths == last else (1 if fit else 0)
                last = [list(p) for p in paths]
                if cfg.patience and same >= cfg.patience:
                    # Return the reward whose greedy paths were checked, not the one
                    # after this update: that one may route differently (measured
                    # with several demonstrations: match 0.24 after a stop at 1.0).
                    kept = checked
                    if progress:
                        progress(cfg.iterations, cfg.iterations)
                    break
            else:
                if cfg.patience and best is not None:
                    # No early stop: return the checked reward whose greedy paths were
                    # best (all reached, then the worst match; the latest of equals).
                    kept = best[1]
            q = exact.final(mdp_reward(kept))
        else:
            learner = QLearner(mdp, target, cfg.qlearning, rng, cost)
            counts = np.zeros(mdp.n_states)
            n_traj, gnorm = 0, 0.0
            reward = mdp_reward().tolist()
            for ep in range(1, cfg.episodes + 1):
                if ep % cfg.update_every == 0 and n_traj:
                    # Compare visitation *distributions*: epsilon-greedy episodes are
                    # longer than the demonstration while epsilon is high, and the
                    # unnormalised difference would push every reward down at once
                    # and saturate the tanh (measured: g = -1 everywhere by episode 300).
                    mu_hat = counts / counts.sum() * mu_d.sum()
                    gnorm = model.ascend((beta * (mu_d - mu_hat)).astype(np.float32))
                    reward = mdp_reward().tolist()
                    counts[:] = 0.0
                    n_traj = 0
                learner.episode(starts[(ep - 1) % len(starts)], reward, counts)
                n_traj += 1
                rows.append(row(ep, learner.q, gnorm))
                if progress:
                    progress(ep, cfg.episodes)
            q = learner.q
        path, reached = greedy_rollout(mdp.next_state, q, starts[0], target, cfg.rollout_steps)
        return IRLResult(
            algo=self.algo,
            estimator=cfg.estimator,
            reward=(model.values() if kept is None else kept).copy(),
            mdp_reward=mdp_reward(kept),
            q=q,
            history=IRLHistory(*(np.asarray(c) for c in zip(*rows, strict=True))),
            path=path,
            reached_target=reached,
            wall_s=time.perf_counter() - t0,
            reward_scale=float(scale),
        )


class _NumpyExact:
    """The NumPy reference: warm-started Jacobi soft VI, time-stepped forward pass."""

    def __init__(self, next_state: NDArray[np.int64], target: int, gamma: float) -> None:
        self.next_state, self.target, self.gamma = next_state, target, gamma
        self.counts = count_matrix(next_state)
        self.forward = VisitationSolver(next_state)
        self.v: NDArray[np.float64] | None = None

    def _solve(self, reward: NDArray[np.float32]) -> NDArray[np.float64]:
        q, self.v, _ = soft_value_iteration(
            self.next_state, reward, self.target, self.gamma, self.v, counts=self.counts
        )
        return q

    def step(
        self, reward: NDArray[np.float32], d0: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(Q (S, A), E[mu] (S,)) of the soft-optimal policy under ``reward``."""
        q = self._solve(reward)
        assert self.v is not None
        mu, _ = self.forward.visitation(soft_policy(q, self.v), d0, self.target)
        return q, mu

    def final(self, reward: NDArray[np.float32]) -> NDArray[np.float64]:
        """Q (S, A) under ``reward``."""
        return self._solve(reward)


class _CompiledExact:
    """:class:`~cosurg.lfd.soft_vi.ExactSolver`; each solve sweeps in the order of
    decreasing value of the previous one (the reward changes little per update)."""

    def __init__(self, next_state: NDArray[np.int64], target: int, gamma: float) -> None:
        self.solver = ExactSolver(next_state)
        self.target, self.gamma = target, gamma
        self.order: NDArray[np.int64] | None = None
        self.q = np.empty((self.solver.n_states, self.solver.n_actions))

    def step(
        self, reward: NDArray[np.float32], d0: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(Q (S, A), E[mu] (S,)); Q is a buffer that the next step overwrites."""
        v, _ = self.solver.values(reward, self.target, self.gamma, self.order)
        up = np.argsort(v, kind="stable")
        mu, _ = self.solver.visitation(v, d0, self.target, self.gamma, order=up)
        self.order = up[::-1].copy()
        return self.solver.q(reward, v, self.target, self.gamma, out=self.q), mu

    def final(self, reward: NDArray[np.float32]) -> NDArray[np.float64]:
        v, _ = self.solver.values(reward, self.target, self.gamma, self.order)
        return self.solver.q(reward, v, self.target, self.gamma)


def _exact_solver(
    solver: str, next_state: NDArray[np.int64], target: int, gamma: float
) -> _NumpyExact | _CompiledExact:
    if solver == "numpy":
        return _NumpyExact(next_state, target, gamma)
    return _CompiledExact(next_state, target, gamma)


def _as_demos(
    demo_states: NDArray[np.int64] | Sequence[NDArray[np.int64]],
) -> list[NDArray[np.int64]]:
    if isinstance(demo_states, np.ndarray) and demo_states.ndim == 1:
        seq: Sequence[ArrayLike] = [demo_states]
    else:
        seq = list(demo_states)
    demos = [np.asarray(d, dtype=np.int64) for d in seq]
    if not demos:
        raise ConfigError("demonstrations: need at least one")
    for i, d in enumerate(demos):
        if d.ndim != 1 or d.size < 2:
            raise ConfigError(f"demonstration {i + 1} cell path: need at least 2 cells")
        if d[-1] != demos[0][-1]:
            raise ConfigError(
                f"demonstration {i + 1} ends in cell {int(d[-1])}, demonstration 1 in "
                f"{int(demos[0][-1])}; several demonstrations must share their target"
            )
    return demos


def detour_need(mdp: GridMDP, demo_states: NDArray[np.int64]) -> float:
    """max over cell pairs of ``(j - i - d) / (2 (d - 1))``, see :func:`resolve_reward_scale`.

    ``d`` is the number of moves between cells i < j of the demonstration (Chebyshev
    distance with 26 neighbours, Manhattan with 6); pairs with d < 2 or j - i <= d
    are left out (no undemonstrated cell to pay for, or no saving).
    """
    cells = mdp.grid.unravel(np.asarray(demo_states, dtype=np.int64))
    n = len(cells)
    idx = np.arange(n)
    best = 0.0
    for a in range(0, n, 512):  # row blocks: (512, T) temporaries
        diff = np.abs(cells[a : a + 512, None, :] - cells[None, :, :])
        d = diff.max(axis=-1) if mdp.connectivity == 26 else diff.sum(axis=-1)
        along = np.abs(idx[a : a + 512, None] - idx[None, :])
        ok = (d >= 2) & (along > d)
        if ok.any():
            best = max(best, float(((along - d)[ok] / (2.0 * (d[ok] - 1))).max()))
    return best


def resolve_reward_scale(
    mdp: GridMDP, demos: Sequence[NDArray[np.int64]], config: IRLConfig
) -> float:
    """beta of the run: ``config.reward_scale``, or for ``"auto"`` the scale a detour needs.

    Demonstrated cells cost ``kappa = log|A| + margin`` nats a step at best, the
    others ``kappa + 2 beta``. Leaving the demonstration between cells i and j at
    ``d`` moves apart skips ``j - i - d`` demonstrated steps and pays ``d - 1``
    undemonstrated cells, so the demonstrated route is the cheaper only when
    ``beta > kappa (j - i - d) / (2 (d - 1))``. ``auto`` takes
    ``max(AUTO_MIN_SCALE, detour_safety * kappa * need)`` over all demonstrations.
    """
    if config.reward_scale != "auto":
        return float(config.reward_scale)
    kappa = float(np.log(mdp.n_actions)) + config.step_margin
    need = max(detour_need(mdp, d) for d in demos)
    return max(AUTO_MIN_SCALE, config.detour_safety * kappa * need)


class MaxEntIRL(_MaxEntBase):
    """Linear MaxEnt IRL (Ziebart et al. 2008) with one-hot features: r = theta^T f."""

    algo: Algo = "linear"

    def _model(self, rng: np.random.Generator) -> _RewardModel:
        return _LinearReward(self.mdp.n_states, self.config.step_size, self.config.weight_decay)


class DeepMaxEntIRL(_MaxEntBase):
    """MaxEnt Deep IRL (Wulfmeier et al. 2016): r = g(f, theta), the 16-8-1 net of eq. (1)."""

    algo: Algo = "deep"
    projects_length = True

    def _model(self, rng: np.random.Generator) -> _RewardModel:
        cfg = self.config
        inward = cfg.inward_slope and cfg.estimator == "exact"
        return _NetReward(self.mdp.n_states, cfg.step_size, cfg.weight_decay, rng, inward)


def make_irl(
    algo: str, mdp: GridMDP, config: IRLConfig | None = None, seed: int = 0
) -> _MaxEntBase:
    """The IRL algorithm named ``algo`` (``deep`` or ``linear``)."""
    if algo == "deep":
        return DeepMaxEntIRL(mdp, config, seed)
    if algo == "linear":
        return MaxEntIRL(mdp, config, seed)
    raise ConfigError(f"algo: {algo!r}; expected one of {ALGOS}")
