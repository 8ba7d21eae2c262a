"""The sampled estimator: Q-learning updates by hand, convergence to value iteration,
and Monte-Carlo visitation against the exact forward pass."""

import numpy as np
import pytest

from cosurg.lfd import GridMDP, QLearningConfig
from cosurg.lfd.qlearning import QLearner, sample_visitation
from cosurg.lfd.soft_vi import VisitationSolver, soft_policy, soft_value_iteration
from cosurg.workspace import Grid


@pytest.fixture(scope="module")
def small():
    return GridMDP(Grid(shape=(4, 4, 4)))


def test_one_update_by_hand(small):
    # A start next to the target, no exploration: one step, one terminal update.
    g = small.grid
    target, start = int(g.ravel([0, 0, 0])), int(g.ravel([1, 1, 1]))
    cfg = QLearningConfig(epsilon0=0.0, epsilon_min=0.0, learning_rate=0.5, gamma=0.9)
    cost = 3.0
    ql = QLearner(small, target, cfg, np.random.default_rng(0), cost)
    # Potential: -k c * Chebyshev distance to the target.
    assert ql.potential[start] == pytest.approx(-3.0)
    assert ql.potential[target] == 0.0
    reward = np.full(small.n_states, -2.0)
    # Move the argmax onto the diagonal step to the target (all Q are 0: argmax is action 0).
    a_diag = int(np.flatnonzero(small.next_state[start] == target)[0])
    ql.q[start, a_diag] = 1e-9
    counts = np.zeros(small.n_states)
    steps = ql.episode(start, reward, counts)
    assert steps == 1
    shaped = -2.0 + 0.9 * 0.0 - (-3.0)  # r(s') + gamma Phi(s') - Phi(s)
    assert ql.q[start, a_diag] == pytest.approx(1e-9 + 0.5 * (shaped - 1e-9))
    assert counts[start] == 1 and counts[target] == 1 and counts.sum() == 2


def test_epsilon_decays_multiplicatively_to_its_floor(small):
    cfg = QLearningConfig(epsilon0=0.5, epsilon_decay=0.5, epsilon_min=0.1)
    ql = QLearner(small, 0, cfg, np.random.default_rng(0), 1.0)
    counts = np.zeros(small.n_states)
    eps = []
    for _ in range(4):
        ql.episode(small.n_states - 1, np.full(small.n_states, -1.0), counts)
        eps.append(ql.epsilon)
    assert eps == pytest.approx([0.25, 0.125, 0.1, 0.1])


def test_q_converges_to_value_iteration_of_the_shaped_mdp(small):
    # With a fixed reward and enough exploration, the greedy policy is optimal: from
    # every start its path is as short as the Chebyshev distance (constant step reward).
    g = small.grid
    target = int(g.ravel([0, 0, 0]))
    cfg = QLearningConfig(epsilon0=1.0, epsilon_decay=0.999, epsilon_min=0.3, gamma=1.0)
    ql = QLearner(small, target, cfg, np.random.default_rng(1), 1.0)
    reward = np.full(small.n_states, -1.0)
    counts = np.zeros(small.n_states)
    rng = np.random.default_rng(2)
    for _ in range(3000):
        ql.episode(int(rng.integers(small.n_states)), reward, counts)
    # Independent optimum: Q*(s, a) = -(1 + Chebyshev(s', target)) on the unshaped MDP;
    # shaping subtracts Phi(s) = -Chebyshev(s), so Q_shaped = -1 - d(s') + d(s) + ... = Q* - Phi.
    d = np.abs(g.unravel(np.arange(small.n_states))).max(axis=1).astype(float)
    q_star = -(1.0 + d[small.next_state])
    q_star[small.next_state == target] = -1.0
    q_shaped = q_star + d[:, None]
    visited = np.arange(small.n_states) != target
    greedy = ql.q.argmax(1)
    best = q_shaped.max(1)
    chosen = q_shaped[np.arange(small.n_states), greedy]
    np.testing.assert_allclose(chosen[visited], best[visited], atol=1e-9)
    np.testing.assert_allclose(ql.q.max(1)[visited], best[visited], atol=0.05)


def test_sample_visitation_matches_the_exact_forward_pass(small):
    target = 0
    reward = np.full(small.n_states, -4.5)
    q, v, _ = soft_value_iteration(small.next_state, reward, target)
    pi = soft_policy(q, v)
    start = small.n_states - 1
    d0 = np.zeros(small.n_states)
    d0[start] = 1.0
    exact, _ = VisitationSolver(small.next_state).visitation(pi, d0, target)
    mc = sample_visitation(small.next_state, pi, start, target, 4000, np.random.default_rng(0))
    assert mc[start] >= 1.0 and mc[target] == pytest.approx(1.0)
    np.testing.assert_allclose(mc, exact, atol=0.06)
    assert mc.sum() == pytest.approx(exact.sum(), rel=0.03)
