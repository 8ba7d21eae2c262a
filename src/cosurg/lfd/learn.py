"""Demonstrations to a learned policy: the LfD pipeline that every caller shares.

:func:`learn` takes one demonstration; :func:`learn_joint` takes several of one
task and learns one reward that explains them all (the demonstrated visitation
is their mean, as MaxEnt IRL does with several trajectories).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosurg.errors import DataError
from cosurg.lfd.evaluate import IRLSummary, evaluate_policy
from cosurg.lfd.irl import IRLConfig, IRLResult, Progress, make_irl
from cosurg.lfd.mdp import GridMDP, discretise, greedy_rollout
from cosurg.lfd.policy import LearnedPolicy
from cosurg.validate import as_points_mm

END_TOL_MM = 5.0
"""Largest distance of a demonstration's end from the mean end (``learn_joint``) [mm]."""


@dataclass(frozen=True, eq=False)
class Learned:
    """What :func:`learn` and :func:`learn_joint` give.

    Attributes:
        result: the IRL run (reward, Q-table, history, greedy path of the first demo).
        policy: the same, as the object ``cosurg plan`` and the planner read.
        demo_states: (T,) the (first) demonstration's cell path.
        summary: the evaluation of Sec. V-A (success rate, demo match, convergence
            episode, ...); with several demonstrations, the worst of ``per_demo``.
        per_demo: one summary per demonstration, greedy path from its own start.
        demos_mm: the demonstrations' positions [mm] (ends moved to the common target).
        demos_states: their cell paths.
    """

    result: IRLResult
    policy: LearnedPolicy
    demo_states: NDArray[np.int64]
    summary: IRLSummary
    per_demo: tuple[IRLSummary, ...] = ()
    demos_mm: tuple[NDArray[np.float64], ...] = ()
    demos_states: tuple[NDArray[np.int64], ...] = ()


def learn(
    positions_mm: ArrayLike,
    algo: str = "deep",
    config: IRLConfig | None = None,
    seed: int = 0,
    mdp: GridMDP | None = None,
    progress: Progress | None = None,
) -> Learned:
    """Discretise a demonstration, run IRL on it and evaluate the greedy policy.

    Args:
        positions_mm: (N, 3) demonstration positions in the task frame [mm]; the
            first is the start, the last the target.
        algo: ``"deep"`` or ``"linear"``.
        config: IRL configuration (default :class:`IRLConfig`).
        seed: seeds the reward net and the sampled estimator, and the start states
            of the success rate.
        mdp: the grid MDP (default: 22^3 cells, 26 neighbours).
    """
    return _learn([np.asarray(positions_mm, dtype=np.float64)], algo, config, seed, mdp, progress)


def learn_joint(
    demos_mm: Sequence[ArrayLike],
    algo: str = "deep",
    config: IRLConfig | None = None,
    seed: int = 0,
    mdp: GridMDP | None = None,
    progress: Progress | None = None,
    names: Sequence[str] | None = None,
) -> Learned:
    """One reward for several demonstrations of one task (``cosurg learn --joint``).

    The demonstrations may start in different places. Their target is the mean of
    their end points; each is extended by a straight segment from its end to that
    target before it is discretised.

    Args:
        demos_mm: (N_i, 3) positions of each demonstration [mm].
        names: what each demonstration is, for the error message.
        Other arguments as :func:`learn`.

    Raises:
        DataError: an end point lies more than :data:`END_TOL_MM` from the median end
            (from the first demonstration's end, with two).
    """
    names = (
        list(names)
        if names is not None
        else [f"demonstration {i + 1}" for i in range(len(demos_mm))]
    )
    demos = [as_points_mm(d, n) for d, n in zip(demos_mm, names, strict=True)]
    if not demos:
        raise DataError("learn_joint: no demonstrations")
    ends = np.array([d[-1] for d in demos])
    # Reference: the median end (robust to the one that disagrees); of two, the first.
    ref, ref_name = (
        (np.median(ends, axis=0), "the median end")
        if len(demos) > 2
        else (ends[0], f"the end of {names[0]}")
    )
    for d, n in zip(demos, names, strict=True):
        off = float(np.linalg.norm(d[-1] - ref))
        if off > END_TOL_MM:
            raise DataError(
                f"{n}: ends {off:.1f} mm from {ref_name} {np.round(ref, 1).tolist()}; "
                f"expected <= {END_TOL_MM} mm (one task, one target)"
            )
    target = ends.mean(axis=0)
    return _learn([np.vstack([d, target]) for d in demos], algo, config, seed, mdp, progress)


def _learn(
    demos: list[NDArray[np.float64]],
    algo: str,
    config: IRLConfig | None,
    seed: int,
    mdp: GridMDP | None,
    progress: Progress | None,
) -> Learned:
    cfg = config or IRLConfig()
    mdp = mdp or GridMDP()
    states = [discretise(mdp, p) for p in demos]
    res = make_irl(algo, mdp, cfg, seed=seed).fit(states, progress=progress)
    policy = LearnedPolicy(
        mdp.grid,
        mdp.connectivity,
        res.reward,
        res.q,
        int(states[0][0]),
        int(states[0][-1]),
        algo,
        cfg.estimator,
        demos_mm=tuple(demos),
    )
    per = []
    target = int(states[0][-1])
    for p, st in zip(demos, states, strict=True):
        path, reached = greedy_rollout(mdp.next_state, res.q, int(st[0]), target, cfg.rollout_steps)
        r_i = replace(res, path=path, reached_target=reached)
        per.append(evaluate_policy(mdp, r_i, st, p[0], max_steps=cfg.rollout_steps, seed=seed))
    summary = min(per, key=lambda s: (s.demo_match, s.reached_target))
    return Learned(res, policy, states[0], summary, tuple(per), tuple(demos), tuple(states))
