"""Learning from demonstration: the grid MDP, linear and deep MaxEnt IRL, evaluation (Sec. II-A).

* :mod:`~cosurg.lfd.mdp`: the grid MDP as a neighbour table, discretising a demonstration.
* :mod:`~cosurg.lfd.soft_vi`: soft value iteration and exact visitation frequencies.
* :mod:`~cosurg.lfd.qlearning`: the sampled estimator (Algorithm 1's Q-learning episodes).
* :mod:`~cosurg.lfd.reward_net`: the 16-8-1 reward net of eq. (1) and Adam.
* :mod:`~cosurg.lfd.irl`: linear and deep MaxEnt IRL, :class:`IRLConfig`, :class:`IRLResult`.
* :mod:`~cosurg.lfd.history`: :class:`IRLHistory`, the per-update record of a run.
* :mod:`~cosurg.lfd.evaluate`: eq. (12), demo match, success rate, :class:`IRLSummary`.
* :mod:`~cosurg.lfd.policy`: :class:`LearnedPolicy`, the directory ``cosurg learn`` writes.
* :mod:`~cosurg.lfd.learn`: :func:`learn`, the pipeline every caller shares.
* :mod:`~cosurg.lfd.figures`: Fig. 6 (imports matplotlib only when called).
"""

from cosurg.lfd.evaluate import (
    IRLSummary,
    convergence_episode,
    demo_match,
    distance_to_polyline,
    evaluate_policy,
    paper_return,
    reproduction_error,
    start_states,
    success_rate,
)
from cosurg.lfd.figures import plot_learning_curves
from cosurg.lfd.history import IRLHistory
from cosurg.lfd.irl import (
    ALGOS,
    ESTIMATORS,
    DeepMaxEntIRL,
    IRLConfig,
    IRLResult,
    MaxEntIRL,
    make_irl,
)
from cosurg.lfd.learn import END_TOL_MM, Learned, learn, learn_joint
from cosurg.lfd.mdp import GridMDP, discretise, greedy_reaches, greedy_rollout, neighbour_moves
from cosurg.lfd.policy import LearnedPolicy
from cosurg.lfd.qlearning import QLearner, QLearningConfig, sample_visitation
from cosurg.lfd.reward_net import RewardNetConfig
from cosurg.lfd.soft_vi import VisitationSolver, soft_policy, soft_value_iteration

__all__ = [
    "ALGOS",
    "END_TOL_MM",
    "ESTIMATORS",
    "DeepMaxEntIRL",
    "GridMDP",
    "IRLConfig",
    "IRLHistory",
    "IRLResult",
    "IRLSummary",
    "Learned",
    "LearnedPolicy",
    "MaxEntIRL",
    "QLearner",
    "QLearningConfig",
    "RewardNetConfig",
    "VisitationSolver",
    "convergence_episode",
    "demo_match",
    "discretise",
    "distance_to_polyline",
    "evaluate_policy",
    "greedy_reaches",
    "greedy_rollout",
    "learn",
    "learn_joint",
    "make_irl",
    "neighbour_moves",
    "paper_return",
    "plot_learning_curves",
    "reproduction_error",
    "sample_visitation",
    "soft_policy",
    "soft_value_iteration",
    "start_states",
    "success_rate",
]
