"""Exact expected state-visitation frequencies E[mu] (the ``exact`` estimator).

Soft value iteration with a stable log-sum-exp, then a forward pass of the
state-visitation frequencies under the soft-optimal policy (Ziebart et al. 2008,
Algorithm 1), both vectorised over the neighbour table.

Rewards are per state entered; the target is terminal and absorbing:
``V(target) = r(target)``, and its mass leaves the forward pass once counted.
With gamma = 1 the soft values are finite only if every non-terminal state's
reward is below ``-log|A|``; :mod:`cosurg.lfd.irl` guarantees that with a step
cost (see there).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

IntArray = NDArray[np.int64]


def count_matrix(next_state: IntArray) -> sp.csr_matrix:
    """(S, S) sparse matrix M[s, s'] = number of actions taking s to s'."""
    n_s, n_a = next_state.shape
    m = sp.csr_matrix(
        (np.ones(n_s * n_a), next_state.ravel(), np.arange(0, n_s * n_a + 1, n_a)),
        shape=(n_s, n_s),
    )
    m.sum_duplicates()
    return m


def soft_value_iteration(
    next_state: IntArray,
    reward: NDArray[np.floating],
    target: int,
    gamma: float = 1.0,
    v0: NDArray[np.floating] | None = None,
    tol: float = 1e-4,
    max_iters: int = 2000,
    counts: sp.csr_matrix | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """Soft Bellman iteration Q(s,a) = r(s) + gamma V(s'), V(s) = logsumexp_a Q(s,a).

    A sweep computes ``V = r + log(M @ exp(gamma (V - c))) + gamma c`` with the
    action-count matrix M and the global shift ``c = max V``: one sparse
    mat-vec (S*A non-zeros) instead of an (S, A) gather, max, exp and sum
    (measured on 22^3 x 26: 0.15 ms against 1.4 ms a sweep). The shift keeps it
    stable while V spans less than about 700 nats; rows whose sum underflows are
    summed again in bands of 600 nats (:func:`_logsumexp_banded`), which is
    stable for any range. It runs in float64: the shifted exponentials span e^-320 on the
    22^3 grid, below float32's smallest normal number (e^-87).

    Args:
        next_state: (S, A) neighbour table.
        reward: (S,) reward of each state.
        target: terminal state, V(target) = r(target).
        v0: (S,) warm start (the previous solution); zeros if None.
        tol: stop when max |V_new - V| < tol [nats].
        counts: :func:`count_matrix` of ``next_state``, if already built.
    Returns:
        (Q (S, A), V (S,), sweeps used).
    """
    m = count_matrix(next_state) if counts is None else counts
    r = np.asarray(reward, dtype=np.float64)
    v = np.zeros_like(r) if v0 is None else np.array(v0, dtype=np.float64)
    v[target] = r[target]
    n = 0
    for n in range(1, max_iters + 1):  # noqa: B007
        v_new = r + _logsumexp_banded(m, gamma * v, next_state)
        v_new[target] = r[target]
        delta = float(np.max(np.abs(v_new - v)))
        v = v_new
        if delta < tol:
            break
    q = r[:, None] + gamma * v[next_state]
    q[target] = r[target]
    return q, v, n


_BAND_NATS = 600.0  # a band's exponentials span e^-600 .. e^+700: no overflow, no underflow


def _logsumexp_banded(
    m: sp.csr_matrix, x: NDArray[np.float64], next_state: IntArray
) -> NDArray[np.float64]:
    """log(M @ exp(x)) per row, stable for any range of x, in a few sparse mat-vecs.

    A row whose sum underflows with the shift ``c = max x`` is summed again with the
    shift ``c - 600``, then ``c - 1200`` and so on. A row that underflowed at one band
    has every term below ``e^-600`` of the previous shift, so at the next band its
    terms are below ``e^+700`` and nothing overflows (the exponent is capped there
    for the rows already done). With rewards of -100 nats a cell the values span
    thousands of nats; one band per 600 nats keeps this at a few mat-vecs a sweep
    instead of the (S, A) gather of :func:`_logsumexp_rows` (10x slower at 22^3).
    """
    c = float(x.max())
    y = m @ np.exp(x - c)
    good = y > 1e-280
    out = np.log(np.where(good, y, 1.0)) + c
    for k in range(1, 64):
        if good.all():
            return out
        ck = c - _BAND_NATS * k
        yk = m @ np.exp(np.minimum(x - ck, 700.0))
        new = ~good & (yk > 1e-280)
        out[new] = np.log(yk[new]) + ck
        good |= new
    rest = np.flatnonzero(~good)  # values below e^-38000: cannot happen with finite rewards
    out[rest] = _logsumexp_rows(x[next_state[rest]])
    return out


def _logsumexp_rows(x: NDArray[np.float64]) -> NDArray[np.float64]:
    mx = x.max(axis=1)
    return mx + np.log(np.exp(x - mx[:, None]).sum(axis=1))


class VisitationSolver:
    """Forward pass of state-visitation frequencies on a fixed neighbour table.

    Holds the sparsity structure of P^T (rows s', columns s) once; each pass only
    refills its values with the policy, so a pass is T sparse mat-vecs with S*A
    non-zeros each.
    """

    def __init__(self, next_state: IntArray) -> None:
        n_s, n_a = next_state.shape
        rows = next_state.ravel()
        cols = np.repeat(np.arange(n_s), n_a)
        self._perm = np.argsort(rows, kind="stable")
        indptr = np.r_[0, np.cumsum(np.bincount(rows, minlength=n_s))]
        self._pt = sp.csr_matrix(
            (np.zeros(rows.size, np.float64), cols[self._perm], indptr), shape=(n_s, n_s)
        )
        self.n_states = n_s

    def visitation(
        self,
        policy: NDArray[np.floating],
        start_dist: NDArray[np.floating],
        target: int,
        tol: float = 1e-6,
        max_steps: int = 1000,
    ) -> tuple[NDArray[np.float64], int]:
        """Expected visits of each state on paths from ``start_dist`` until the target.

        Args:
            policy: (S, A) action probabilities.
            start_dist: (S,) initial state distribution.
            tol: stop when the mass still travelling is below ``tol``.
        Returns:
            (mu (S,), steps used). mu sums to the expected path length + 1.
        """
        self._pt.data[:] = np.asarray(policy).ravel()[self._perm]
        d = np.asarray(start_dist, dtype=np.float64).copy()
        mu = d.copy()
        steps = 0
        for steps in range(1, max_steps + 1):  # noqa: B007
            d[target] = 0.0  # absorbed: counted once, goes nowhere
            d = self._pt @ d
            mu += d
            if d.sum() - d[target] < tol:
                break
        return mu, steps


def soft_policy(q: NDArray[np.floating], v: NDArray[np.floating]) -> NDArray[np.float64]:
    """pi(a|s) = exp(Q(s,a) - V(s)), (S, A), rows normalised."""
    p = np.exp(q - v[:, None])
    p /= p.sum(axis=1, keepdims=True)
    return p
