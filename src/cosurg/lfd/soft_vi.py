"""Exact expected state-visitation frequencies E[mu] (the ``exact`` estimator).

Soft value iteration with a stable log-sum-exp, then a forward pass of the
state-visitation frequencies under the soft-optimal policy (Ziebart et al. 2008,
Algorithm 1). Two implementations of the same fixed points:

* :class:`ExactSolver` (what IRL uses): compiled Gauss-Seidel sweeps in value
  order, cold-started from V = -inf, and the forward pass as a linear solve
  (:mod:`cosurg.lfd._kernels`); 3-6 sweeps a solve on 22^3 detours.
* :func:`soft_value_iteration` and :class:`VisitationSolver`: the NumPy reference,
  Jacobi sweeps and a time-stepped forward pass vectorised over the neighbour
  table (36-38 sweeps a solve, warm-started, and one mat-vec per step). Kept as
  the independent check of the compiled one and as the benchmark's "before".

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
FloatArray = NDArray[np.float64]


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


class ExactSolver:
    """Soft values, soft policy and visitation frequencies on a fixed neighbour table,
    compiled (see :mod:`cosurg.lfd._kernels`).

    Holds the predecessor table (the transpose of ``next_state``) and the buffers of
    a run, built once.

    Args:
        next_state: (S, A) neighbour table.
    """

    def __init__(self, next_state: IntArray) -> None:
        from cosurg.lfd import _kernels

        self._k = _kernels
        # an own, writable copy: one compiled signature (GridMDP's table is read-only)
        self.next_state = np.array(next_state, dtype=np.int64, order="C")
        n_s, n_a = self.next_state.shape
        self._indptr, self._src = _kernels.predecessors(self.next_state)
        self._res = np.empty(n_s)
        self._bfs: dict[int, IntArray] = {}
        self.n_states, self.n_actions = n_s, n_a

    def order_from(self, target: int) -> IntArray:
        """(S,) states breadth-first from ``target``: the sweep order of a first solve."""
        if target not in self._bfs:
            self._bfs[target] = self._k.bfs_order(self._indptr, self._src, int(target))
        return self._bfs[target]

    def values(
        self,
        reward: NDArray[np.floating],
        target: int,
        gamma: float = 1.0,
        order: IntArray | None = None,
        tol: float = 1e-4,
        max_sweeps: int = 2000,
    ) -> tuple[FloatArray, int]:
        """Soft values V (S,) with V(target) = r(target), and the sweeps used.

        Starts from V = -inf (the iterates rise to the fixed point) and sweeps in
        ``order``: best the states by decreasing value (a previous solution's,
        ``np.argsort(-v)``); default breadth-first from the target.

        Args:
            reward: (S,) reward of each state entered.
            tol: stop when a sweep changes no value by more than ``tol`` [nats].
        """
        r = np.ascontiguousarray(reward, dtype=np.float64)
        v = np.full(self.n_states, -np.inf)
        order = self.order_from(target) if order is None else np.asarray(order, np.int64)
        n = self._k.soft_vi_sweeps(
            self.next_state, r, int(target), float(gamma), v, order, tol, max_sweeps
        )
        return v, int(n)

    def q(
        self,
        reward: NDArray[np.floating],
        v: FloatArray,
        target: int,
        gamma: float = 1.0,
        out: FloatArray | None = None,
    ) -> FloatArray:
        """Q (S, A) = r(s) + gamma V(s'), Q(target, .) = r(target) (into ``out`` if given)."""
        q = np.empty((self.n_states, self.n_actions)) if out is None else out
        r = np.ascontiguousarray(reward, dtype=np.float64)
        self._k.soft_q(self.next_state, r, v, int(target), float(gamma), q)
        return q

    def visitation(
        self,
        v: FloatArray,
        start_dist: NDArray[np.floating],
        target: int,
        gamma: float = 1.0,
        order: IntArray | None = None,
        tol: float = 1e-6,
        max_sweeps: int = 1000,
    ) -> tuple[FloatArray, int]:
        """Expected visits of each state under the soft policy of ``v``, from
        ``start_dist`` until the target (counted once, absorbing).

        Args:
            v: (S,) soft values (:meth:`values`).
            start_dist: (S,) initial state distribution.
            order: sweep order, best by increasing value; default ``np.argsort(v)``.
            tol: stop when the mass not yet at the target is below ``tol`` (relative).
        Returns:
            (mu (S,), sweeps used). mu sums to the expected path length + 1.
        """
        order = np.argsort(v, kind="stable") if order is None else np.asarray(order, np.int64)
        d0 = np.ascontiguousarray(start_dist, dtype=np.float64)
        mu = np.empty(self.n_states)
        n = self._k.visitation_push(
            self.next_state, v, float(gamma), d0, int(target), order, tol, max_sweeps, mu,
            self._res,
        )  # fmt: skip
        return mu, int(n)

    def policy(self, v: FloatArray, gamma: float = 1.0) -> FloatArray:
        """pi(a|s) (S, A) of the soft values ``v``: softmax_a gamma V(s'_a) (the
        target's row is never used: it absorbs)."""
        pi = np.empty((self.n_states, self.n_actions))
        self._k.soft_policy(self.next_state, v, float(gamma), pi)
        return pi
