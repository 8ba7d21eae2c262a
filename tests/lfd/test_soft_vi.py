"""Soft value iteration and visitation frequencies against hand and independent values."""

import numpy as np
import pytest

from cosurg.lfd.mdp import GridMDP
from cosurg.lfd.qlearning import sample_visitation
from cosurg.lfd.soft_vi import ExactSolver, VisitationSolver, soft_policy, soft_value_iteration
from cosurg.workspace import Grid, Workspace

SOLVERS = ["numpy", "compiled"]


def solve(solver, nxt, r, target, start_dist, tol=1e-12):
    """(V, pi, E[mu]) by the NumPy reference or the compiled ExactSolver."""
    if solver == "numpy":
        q, v, _ = soft_value_iteration(nxt, r, target, tol=tol)
        pi = soft_policy(q, v)
        mu, _ = VisitationSolver(nxt).visitation(pi, start_dist, target, tol=1e-14)
        return v, pi, mu
    ex = ExactSolver(nxt)
    v, _ = ex.values(r, target, tol=tol)
    mu, _ = ex.visitation(v, start_dist, target, tol=1e-14)
    return v, ex.policy(v), mu


def chain(n: int) -> np.ndarray:
    """A 1-D chain: action 0 = left (stays at 0), action 1 = right (stays at the end)."""
    s = np.arange(n)
    return np.stack([np.maximum(s - 1, 0), np.minimum(s + 1, n - 1)], axis=1)


@pytest.mark.parametrize("solver", SOLVERS)
def test_two_state_chain_by_hand(solver):
    # From s0: right -> target, left -> stay. e^V0 = e^r0 (e^VT + e^V0)
    # => V0 = r0 + rT - log(1 - e^r0); pi(stay) = e^r0; E[visits of s0] = 1 / (1 - e^r0).
    r0, rt = -1.3, -0.4
    nxt = chain(2)
    v, pi, mu = solve(solver, nxt, np.array([r0, rt]), 1, np.array([1.0, 0.0]))
    assert v[1] == pytest.approx(rt)
    assert v[0] == pytest.approx(r0 + rt - np.log(1 - np.exp(r0)), abs=1e-9)
    assert pi[0, 0] == pytest.approx(np.exp(r0), abs=1e-9)
    assert mu[0] == pytest.approx(1 / (1 - np.exp(r0)), rel=1e-9)
    assert mu[1] == pytest.approx(1.0, abs=1e-9)


@pytest.fixture(scope="module")
def chain_paths():
    """Every path of at most 16 moves from state 0 that first hits the target 3 on a
    4-chain, by depth-first enumeration: (log weights, visit counts)."""
    n, target, start, max_len = 4, 3, 0, 16
    nxt = chain(n)
    r = np.array([-2.0, -1.5, -2.5, -0.5])
    logw, visits = [], []
    stack = [(start, [start])]
    while stack:
        s, states = stack.pop()
        if s == target:
            logw.append(r[states].sum())
            visits.append(np.bincount(states, minlength=n))
            continue
        if len(states) <= max_len:
            for a in (0, 1):
                stack.append((int(nxt[s, a]), [*states, int(nxt[s, a])]))
    return nxt, r, np.array(logw), np.array(visits)


@pytest.mark.parametrize("solver", SOLVERS)
def test_chain_against_brute_force_path_enumeration(solver, chain_paths):
    # V(s0) = log sum over action sequences first hitting the target of exp(sum of r on visits);
    # E[mu](s) = sum over those paths of P(path) * visits of s.
    nxt, r, logw, visits = chain_paths
    n, target, start = 4, 3, 0
    z = np.exp(logw).sum()
    # the tail of longer paths is at most (2 e^-1.5)^16 = 3e-6 relative: negligible here
    v, _, mu = solve(solver, nxt, r, target, np.eye(n)[start])
    assert v[start] == pytest.approx(np.log(z), abs=1e-3)
    mu_bf = (np.exp(logw)[:, None] * visits).sum(0) / z
    np.testing.assert_allclose(mu, mu_bf, rtol=2e-2, atol=1e-3)


@pytest.fixture(scope="module")
def small_grid():
    mdp = GridMDP(Grid(Workspace((0, 0, 0), (3, 3, 3)), (3, 3, 3)), 26)
    rng = np.random.default_rng(3)
    r = -np.log(26) - 1.0 - rng.uniform(0, 2, mdp.n_states)
    return mdp, r, 0, mdp.n_states - 1


@pytest.mark.parametrize("solver", SOLVERS)
def test_3x3x3_values_match_a_linear_solve(small_grid, solver):
    # Independent route: z = exp(V) solves z = e^r * (M z) with z_T = e^{r_T}, a linear system.
    mdp, r, start, target = small_grid
    n = mdp.n_states
    m = np.zeros((n, n))
    for s in range(n):
        for s2 in mdp.next_state[s]:
            m[s, s2] += 1
    a = np.eye(n) - np.exp(r)[:, None] * m
    a[target] = 0
    a[target, target] = 1
    b = np.zeros(n)
    b[target] = np.exp(r[target])
    z = np.linalg.solve(a, b)
    v, _, _ = solve(solver, mdp.next_state, r, target, np.eye(n)[start])
    np.testing.assert_allclose(v, np.log(z), atol=1e-8)


@pytest.mark.parametrize("solver", SOLVERS)
def test_3x3x3_visitation_matches_a_linear_solve(small_grid, solver):
    mdp, r, start, target = small_grid
    n = mdp.n_states
    _, pi, mu = solve(solver, mdp.next_state, r, target, np.eye(n)[start])
    p = np.zeros((n, n))
    for s in range(n):
        if s == target:
            continue
        for a, s2 in enumerate(mdp.next_state[s]):
            p[s, s2] += pi[s, a]
    mu_solve = np.linalg.solve(np.eye(n) - p.T, np.eye(n)[start])
    np.testing.assert_allclose(mu, mu_solve, atol=1e-8)
    assert mu[target] == pytest.approx(1.0)


def test_exact_and_sampled_visitation_agree_within_sampling_error(small_grid):
    mdp, r, start, target = small_grid
    q, v, _ = soft_value_iteration(mdp.next_state, r, target, tol=1e-12)
    pi = soft_policy(q, v)
    mu, _ = VisitationSolver(mdp.next_state).visitation(
        pi, np.eye(mdp.n_states)[start], target, tol=1e-12
    )
    n_ep = 20000
    mu_s = sample_visitation(mdp.next_state, pi, start, target, n_ep, np.random.default_rng(0))
    # visits per episode are bounded, so the standard error is about sqrt(var / n); var <= mu (mu+1)
    se = np.sqrt(mu * (mu + 1) / n_ep) + 1e-9
    assert np.all(np.abs(mu_s - mu) < 5 * se)


def test_soft_values_warm_start_converges_to_same_fixed_point(small_grid):
    mdp, r, _, target = small_grid
    _, v_cold, n_cold = soft_value_iteration(mdp.next_state, r, target, tol=1e-10)
    _, v_warm, n_warm = soft_value_iteration(mdp.next_state, r, target, v0=v_cold + 0.01, tol=1e-10)
    np.testing.assert_allclose(v_warm, v_cold, atol=1e-8)


@pytest.mark.parametrize("solver", SOLVERS)
def test_wide_value_range_uses_the_stable_fallback(solver):
    # A long chain with a big step cost spans far more than 700 nats, where a
    # global shift underflows: the reference sums in bands, the compiled solver
    # keeps each state's exponent in bands of 512 nats.
    n = 80
    nxt = chain(n)
    r = np.full(n, -12.0)
    v, _, mu = solve(solver, nxt, r, n - 1, np.eye(n)[0], tol=1e-10)
    assert np.all(np.isfinite(mu)) and mu[n - 1] == pytest.approx(1.0)
    # the far end is visited once (leaving it leftwards is e^-12 likely per step)
    assert mu[0] == pytest.approx(1.0, abs=1e-4)
    assert np.all(np.isfinite(v))
    # far from the target the best path dominates: V(s) ~ -12 (n - s)
    assert v[0] == pytest.approx(-12.0 * n, rel=1e-3)


@pytest.mark.parametrize("beta", [5.0, 95.0])
def test_compiled_solver_matches_the_reference_on_22_cubed(beta):
    # An IRL-like reward on the default grid: a tube of demonstrated cells (g = +1)
    # bent away from the target, g = -1 elsewhere, r = beta g - beta - log 26 - 1
    # (beta 95 spans ~10^4 nats: the band arithmetic of both is exercised).
    mdp = GridMDP()
    g = mdp.grid
    cells = [(4, 4 + i, 10) for i in range(12)] + [(4 + i, 15, 10) for i in range(1, 12)]
    cells += [(15, 15 - i, 10) for i in range(1, 10)]
    demo = g.ravel(np.array(cells))
    reward = np.full(mdp.n_states, -1.0)
    reward[demo] = 1.0
    r = beta * reward - beta - np.log(26) - 1.0
    target, d0 = int(demo[-1]), np.zeros(mdp.n_states)
    d0[demo[0]] = 1.0
    q_ref, v_ref, n_ref = soft_value_iteration(mdp.next_state, r, target, tol=1e-9)
    mu_ref, _ = VisitationSolver(mdp.next_state).visitation(
        soft_policy(q_ref, v_ref), d0, target, tol=1e-12
    )
    ex = ExactSolver(mdp.next_state)
    v, sweeps = ex.values(r, target, tol=1e-9)
    np.testing.assert_allclose(v, v_ref, atol=1e-6, rtol=0)
    assert sweeps < n_ref  # cold, breadth-first (measured: 25-29 against 48-49)
    mu, _ = ex.visitation(v, d0, target, tol=1e-12)
    np.testing.assert_allclose(mu, mu_ref, atol=1e-8, rtol=0)
    np.testing.assert_allclose(ex.q(r, v, target), q_ref, atol=1e-6, rtol=0)
    # In order of decreasing value (as IRL sweeps, from the previous update's values)
    # a sweep follows whole paths: measured 6 sweeps against Jacobi's 48-49.
    v2, sweeps2 = ex.values(r, target, order=np.argsort(-v_ref), tol=1e-9)
    assert sweeps2 <= n_ref / 5
    np.testing.assert_allclose(v2, v_ref, atol=1e-6, rtol=0)
