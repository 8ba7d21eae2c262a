"""From a learned policy to a planned path (Sec. II-B, first paragraph).

The greedy policy of the learned Q-table is rolled out from the start cell to
the target cell. The result is a cell path, and then a path through the cell
centres in mm. Two choices here are our own:

* The exact positions replace the end cell centres. The first centre is
  replaced by the exact start position. When the target is reached, the last
  centre is replaced by the exact target position. The planned path then
  starts where the tool is and ends on the target, and the ends do not jog to
  the cell centres. If the start already lies in the target cell, the path is
  the two points [start, target], and ``states`` repeats that cell.
* A policy that fails to reach the target is not an error. The rollout stops
  when the greedy policy would revisit a state, or after ``max_steps`` moves.
  It returns ``reached=False``, and ``path_mm`` then ends at the last centre
  visited. The caller decides what to do.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosurg.errors import ConfigError, DataError
from cosurg.lfd.mdp import greedy_rollout
from cosurg.planning.smoothing import DEFAULT_SPACING_MM, smooth_path
from cosurg.validate import as_point_mm, as_points_mm
from cosurg.workspace import Grid

if TYPE_CHECKING:
    from cosurg.lfd import IRLConfig, Learned
    from cosurg.lfd.policy import LearnedPolicy

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


class Rollout(NamedTuple):
    """A greedy rollout of a learned policy."""

    path_mm: FloatArray
    """(K, 3) raw path [mm]: cell centres, with the exact start and target at the ends."""
    states: IntArray
    """(K,) grid states visited, the start cell first."""
    reached: bool
    """Whether the rollout ended in the target cell."""


class PlannedPath(NamedTuple):
    """A rollout and its smoothed path."""

    raw_mm: FloatArray
    """(K, 3) raw cell path [mm] (:attr:`Rollout.path_mm`)."""
    smooth_mm: FloatArray
    """(M, 3) smoothed path [mm], evenly spaced (:func:`~cosurg.planning.smooth_path`)."""
    states: IntArray
    """(K,) grid states of the rollout."""
    reached: bool
    """Whether the rollout reached the target cell."""


def _position(grid: Grid, p: ArrayLike, name: str) -> FloatArray:
    """Validate a task-frame position: (3,) finite, inside the grid's workspace."""
    q = as_point_mm(p, name)
    if not bool(grid.workspace.contains(q)):
        ws = grid.workspace
        raise ConfigError(
            f"{name}: {q.tolist()} mm lies outside the workspace [{list(ws.lo)}, {list(ws.hi)}] mm"
        )
    return q


def rollout_policy(
    policy: LearnedPolicy,
    start_mm: ArrayLike | None = None,
    target_mm: ArrayLike | None = None,
    *,
    max_steps: int | None = None,
) -> Rollout:
    """Roll out the greedy policy ``argmax_a q(s, a)`` from a start position.

    Args:
        policy: a learned policy; uses its ``grid``, ``connectivity``, ``q``
            (S, A), ``start_state`` and ``target_state``.
        start_mm: (3,) start position [mm]; default: the centre of
            ``policy.start_state``.
        target_mm: (3,) target position [mm]; default: the centre of
            ``policy.target_state``. The rollout stops in its cell.
        max_steps: largest number of moves; default: the number of states,
            which no loop-free rollout can exceed.

    Returns:
        The raw path, the states and whether the target cell was reached.

    Raises:
        ConfigError: the start or target is not finite or lies outside the workspace.
    """
    grid = policy.grid
    start = (
        grid.centre_of(policy.start_state)
        if start_mm is None
        else _position(grid, start_mm, "start_mm")
    )
    target = (
        grid.centre_of(policy.target_state)
        if target_mm is None
        else _position(grid, target_mm, "target_mm")
    )
    mdp = policy.mdp()
    steps = mdp.n_states if max_steps is None else int(max_steps)
    if steps < 0:
        raise ConfigError(f"max_steps: expected a count >= 0, got {max_steps}")
    s0, s_target = int(grid.state_of(start)), int(grid.state_of(target))
    states, reached = greedy_rollout(mdp.next_state, policy.q, s0, s_target, steps)
    if reached and states.size == 1:  # the start lies in the target cell
        states = np.repeat(states, 2)
    path = grid.centre_of(states)
    path[0] = start
    if reached:
        path[-1] = target
    return Rollout(path_mm=path, states=states, reached=bool(reached))


def plan_path(
    policy: LearnedPolicy,
    start_mm: ArrayLike | None = None,
    target_mm: ArrayLike | None = None,
    *,
    spacing_mm: float = DEFAULT_SPACING_MM,
    max_steps: int | None = None,
) -> PlannedPath:
    """Roll out the policy and smooth the result (Sec. II-B).

    Arguments as :func:`rollout_policy`, plus the spacing of the smoothed path
    [mm] (:func:`~cosurg.planning.smooth_path`). A rollout that stays in its
    start cell gives a one-point smoothed path. Check ``reached``: the path of
    a policy that fails ends where the policy got stuck.
    """
    ro = rollout_policy(policy, start_mm, target_mm, max_steps=max_steps)
    distinct = np.any(ro.path_mm[1:] != ro.path_mm[:1])
    smooth = smooth_path(ro.path_mm, spacing_mm) if distinct else ro.path_mm[:1].copy()
    return PlannedPath(raw_mm=ro.path_mm, smooth_mm=smooth, states=ro.states, reached=ro.reached)


class DemoPlan(NamedTuple):
    """What :func:`plan_from_demonstration` gives: the IRL run and the planned path."""

    learned: Learned
    """The LfD run (:func:`cosurg.lfd.learn`): reward, Q-table, history, summary."""
    plan: PlannedPath
    """The greedy rollout from the demonstration's start and its smoothed path."""


def plan_from_demonstration(
    positions_mm: ArrayLike,
    irl_config: IRLConfig | None = None,
    seed: int = 0,
    *,
    algo: str = "deep",
    name: str = "demonstration",
    spacing_mm: float = DEFAULT_SPACING_MM,
) -> DemoPlan:
    """Learn from one demonstration and plan the autonomy's path (Sec. II).

    The one place of the rule "the planned path must reach the target".

    Args:
        positions_mm: (N, 3) demonstration positions [mm]; the start first, the target last.
        irl_config: IRL settings (``IRLConfig()`` if omitted).
        seed: seeds the IRL run (see :func:`cosurg.lfd.learn`).
        algo: ``"deep"`` or ``"linear"``.
        name: what the demonstration is, for the error message.
        spacing_mm: point spacing of the smoothed path [mm].

    Raises:
        DataError: the greedy path does not reach the demonstration's target, so
            there is no path for the autonomy to follow.
    """
    from cosurg.lfd import IRLConfig, learn

    p = as_points_mm(positions_mm, f"{name} positions", distinct=True)
    cfg = irl_config if irl_config is not None else IRLConfig()
    done = learn(p, algo, cfg, seed=seed)
    plan = plan_path(done.policy, start_mm=p[0], target_mm=p[-1], spacing_mm=spacing_mm)
    if not plan.reached or len(plan.smooth_mm) < 2:
        raise DataError(
            f"{name}: the learned {algo} IRL policy does not reach the target "
            f"(irl.iterations = {cfg.iterations}); cannot plan a path for the autonomy"
        )
    return DemoPlan(done, plan)
