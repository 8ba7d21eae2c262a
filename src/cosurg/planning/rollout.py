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
* Where the rollout follows a demonstration the policy was learnt from (a cell
  of the rollout is a cell the demonstration passes through, in order), the cell
  centres are replaced by the demonstration's own positions in those cells,
  averaged over 1 mm of arc length (:func:`fit_to_demonstrations`). The grid
  then decides the route, and the demonstration the geometry within a cell: the
  planned path lies within a few hundredths of a mm of the demonstration where
  the policy reproduces it (at 22^3 the cell centres alone lie 1-1.3 mm off on
  average). Cells the demonstration never visited keep their centres.
* A policy that fails to reach the target is not an error. The rollout stops
  when the greedy policy would revisit a state, or after ``max_steps`` moves.
  It returns ``reached=False``, and ``path_mm`` then ends at the last centre
  visited. The caller decides what to do.
"""

from __future__ import annotations

from collections.abc import Sequence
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
    fit_demonstrations: bool = True,
) -> PlannedPath:
    """Roll out the policy and smooth the result (Sec. II-B).

    Arguments as :func:`rollout_policy`, plus the spacing of the smoothed path
    [mm] (:func:`~cosurg.planning.smooth_path`). A rollout that stays in its
    start cell gives a one-point smoothed path. Check ``reached``: the path of
    a policy that fails ends where the policy got stuck. With
    ``fit_demonstrations`` (and ``policy.demos_mm``), the smoothed path follows
    the demonstration where the rollout does (see the module docstring);
    ``False`` smooths the cell centres only, as the paper does.
    """
    ro = rollout_policy(policy, start_mm, target_mm, max_steps=max_steps)
    distinct = np.any(ro.path_mm[1:] != ro.path_mm[:1])
    knots = ro.path_mm
    if distinct and fit_demonstrations and policy.demos_mm:
        knots = fit_to_demonstrations(policy.grid, ro.states, ro.path_mm, policy.demos_mm)
    smooth = smooth_path(knots, spacing_mm) if distinct else ro.path_mm[:1].copy()
    return PlannedPath(raw_mm=ro.path_mm, smooth_mm=smooth, states=ro.states, reached=ro.reached)


_GAP_CELLS = 2  # a demo excursion between two matched cells is kept within this many cells
KNOT_SPACING_MM = 1.0
"""Arc length over which demonstration samples are averaged into one knot [mm]."""


def fit_to_demonstrations(
    grid: Grid,
    states: ArrayLike,
    path_mm: ArrayLike,
    demos_mm: Sequence[ArrayLike],
    knot_spacing_mm: float = KNOT_SPACING_MM,
) -> FloatArray:
    """Knots of the planned path: the demonstration where the rollout follows it.

    Walks the rollout's cells in order. A cell that the demonstration enters after
    the previous matched one contributes the demonstration's samples in it, and
    the samples between two consecutive matched cells when they all lie within 2
    cells of one of the two (a corner the 26-neighbour move cuts, or the tip of a
    turn tighter than a cell that :func:`~cosurg.lfd.mdp.discretise` cut as a
    loop; a longer excursion that the rollout skipped is left out). Other cells
    contribute their centre. Runs of samples are averaged per ``knot_spacing_mm``
    of arc length, which removes tremor below that scale.
    Of several demonstrations, the one that matches most rollout cells is used.

    Args:
        grid: the policy's grid.
        states: (K,) rollout states.
        path_mm: (K, 3) rollout path [mm] (cell centres, exact ends).
        demos_mm: (N_i, 3) demonstrations [mm].
    Returns:
        (M, 3) knots [mm], starting and ending with ``path_mm``'s ends.
    """
    st = np.asarray(states, dtype=np.int64)
    path = np.asarray(path_mm, dtype=np.float64)
    best: tuple[int, list[FloatArray]] | None = None
    for demo in demos_mm:
        d = np.asarray(demo, dtype=np.float64)
        n_matched, pieces = _fit_one(grid, st, path, d, knot_spacing_mm)
        if best is None or n_matched > best[0]:
            best = (n_matched, pieces)
    assert best is not None
    knots = np.vstack([path[:1], *best[1], path[-1:]])
    return knots


def _fit_one(
    grid: Grid, st: IntArray, path: FloatArray, demo: FloatArray, knot_mm: float
) -> tuple[int, list[FloatArray]]:
    cells = grid.state_of(demo)
    ijk_demo = grid.unravel(cells)
    ijk_path = grid.unravel(st)
    # Runs of consecutive samples in one cell: (cell, first, last) in demo order.
    cut = np.flatnonzero(np.diff(cells)) + 1
    run_lo = np.r_[0, cut]
    run_hi = np.r_[cut, len(cells)] - 1
    run_cell = cells[run_lo]
    run_index = np.arange(len(run_lo))
    pieces: list[FloatArray] = []
    # cursor: first run a match may use; prev: (rollout index, last sample) of the last match
    cursor, prev, n_matched = 0, None, 0
    for k in range(len(st)):  # the exact start and target are added around the pieces
        hit = np.flatnonzero((run_cell == st[k]) & (run_index >= cursor))
        if hit.size == 0:
            pieces.append(path[k : k + 1])
            prev = None
            continue
        r = int(hit[0])
        lo, hi = int(run_lo[r]), int(run_hi[r])
        if prev is not None and prev[0] == k - 1 and lo > prev[1] + 1:
            gap = ijk_demo[prev[1] + 1 : lo]
            near = np.minimum(
                np.abs(gap - ijk_path[k - 1]).max(axis=1), np.abs(gap - ijk_path[k]).max(axis=1)
            )
            if np.all(near <= _GAP_CELLS):
                lo = prev[1] + 1
        pieces.append(_binned(demo[lo : hi + 1], knot_mm))
        cursor, prev = r + 1, (k, hi)
        n_matched += 1
    return n_matched, pieces


def _binned(p: FloatArray, knot_mm: float) -> FloatArray:
    """Mean position per ``knot_mm`` of arc length of a run of samples (M, 3)."""
    if len(p) < 2:
        return p
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
    n = max(1, int(np.ceil(s[-1] / knot_mm)))
    b = np.minimum((s / max(s[-1], 1e-12) * n).astype(np.int64), n - 1)
    counts = np.bincount(b, minlength=n)
    keep = counts > 0
    sums = np.stack([np.bincount(b, weights=p[:, i], minlength=n) for i in range(3)], axis=1)
    return sums[keep] / counts[keep, None]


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
        DataError: the greedy path does not reach the demonstration's target, or
            learning failed (:attr:`cosurg.lfd.IRLSummary.ok`: demo match below
            0.9 or a mean reproduction error above 1 mm), so there is no path the
            autonomy should follow. The summary of the returned ``learned``
            carries the reproduction error.
    """
    from dataclasses import replace

    from cosurg.lfd import IRLConfig, learn
    from cosurg.lfd.evaluate import reproduction_error

    p = as_points_mm(positions_mm, f"{name} positions", distinct=True)
    cfg = irl_config if irl_config is not None else IRLConfig()
    done = learn(p, algo, cfg, seed=seed)
    plan = plan_path(done.policy, start_mm=p[0], target_mm=p[-1], spacing_mm=spacing_mm)
    if not plan.reached or len(plan.smooth_mm) < 2:
        raise DataError(
            f"{name}: the learned {algo} IRL policy does not reach the target "
            f"(irl.iterations = {cfg.iterations}); cannot plan a path for the autonomy"
        )
    summary = done.summary.with_reproduction(*reproduction_error(plan.smooth_mm, p))
    if not summary.ok:
        raise DataError(
            f"{name}: learning failed ({'; '.join(summary.problems())}); "
            "cannot use this path for the autonomy"
        )
    return DemoPlan(replace(done, summary=summary), plan)
