"""One demonstration to a learned policy: the LfD pipeline that every caller shares."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosurg.lfd.evaluate import IRLSummary, evaluate_policy
from cosurg.lfd.irl import IRLConfig, IRLResult, Progress, make_irl
from cosurg.lfd.mdp import GridMDP, discretise
from cosurg.lfd.policy import LearnedPolicy


@dataclass(frozen=True, eq=False)
class Learned:
    """What :func:`learn` gives.

    Attributes:
        result: the IRL run (reward, Q-table, history, greedy path).
        policy: the same, as the object ``cosurg plan`` and the planner read.
        demo_states: (T,) the demonstration's cell path.
        summary: the evaluation of Sec. V-A (success rate, demo match, convergence
            episode, ...).
    """

    result: IRLResult
    policy: LearnedPolicy
    demo_states: NDArray[np.int64]
    summary: IRLSummary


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
    cfg = config or IRLConfig()
    mdp = mdp or GridMDP()
    p = np.asarray(positions_mm, dtype=np.float64)
    states = discretise(mdp, p)
    res = make_irl(algo, mdp, cfg, seed=seed).fit(states, progress=progress)
    policy = LearnedPolicy(
        mdp.grid,
        mdp.connectivity,
        res.reward,
        res.q,
        int(states[0]),
        int(states[-1]),
        algo,
        cfg.estimator,
    )
    summary = evaluate_policy(mdp, res, states, p[0], max_steps=cfg.rollout_steps, seed=seed)
    return Learned(res, policy, states, summary)
