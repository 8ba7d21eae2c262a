"""Compiled kernels of exact IRL (numba): Gauss-Seidel soft value iteration, the
soft policy, the forward pass of visitation frequencies and the reward net.

Importing this module imports numba; :mod:`cosurg.lfd.soft_vi` and
:mod:`cosurg.lfd.reward_net` import it on first use. Kernels are compiled on their
first call and cached in ``__pycache__`` (``cache=True``).

Why Gauss-Seidel. Jacobi sweeps (the NumPy reference in :mod:`cosurg.lfd.soft_vi`)
move information one cell per sweep, so a solve needs about as many sweeps as the
longest soft-optimal path has cells (measured: 36-38 sweeps a solve, warm started,
on 22^3 detours). Soft values are dominated by the neighbours nearer the target,
which have the higher values; a sweep in order of decreasing value (the previous
solution's, or breadth-first from the target on a cold start) uses the neighbours
already updated in the same sweep and propagates a whole path at once. The forward
pass is the linear system ``mu = d0 + P^T mu`` solved the same way, in order of
increasing value (upstream first), from ``mu = 0`` so that the iterates rise
monotonically and the mass not yet arrived at the target bounds what is missing.
Both reach the fixed point of the reference to its tolerance, exactly and stably
for any range of values (the log-sum-exp is shifted per state).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
F32Array = NDArray[np.float32]
IntArray = NDArray[np.int64]

_jit = njit(cache=True, error_model="numpy", nogil=True)


@_jit
def predecessors(next_state: IntArray) -> tuple[IntArray, IntArray]:
    """The transpose of the neighbour table as CSR: for each state s', the states s
    with ``next_state[s, a] == s'`` for some a (once per such action).

    Returns:
        (indptr (S+1,), src (S*A,)), ordered by s' then by s.
    """
    n_s, n_a = next_state.shape
    counts = np.zeros(n_s + 1, np.int64)
    for s in range(n_s):
        for a in range(n_a):
            counts[next_state[s, a] + 1] += 1
    indptr = np.cumsum(counts)
    fill = indptr[:-1].copy()
    src = np.empty(n_s * n_a, np.int64)
    for s in range(n_s):
        for a in range(n_a):
            t = next_state[s, a]
            src[fill[t]] = s
            fill[t] += 1
    return indptr, src


@_jit
def bfs_order(indptr: IntArray, src: IntArray, target: int) -> IntArray:
    """States in breadth-first order from ``target`` over the reversed moves; states
    that cannot reach the target come last."""
    n_s = indptr.shape[0] - 1
    order = np.empty(n_s, np.int64)
    seen = np.zeros(n_s, np.bool_)
    order[0] = target
    seen[target] = True
    head, tail = 0, 1
    while head < tail:
        t = order[head]
        head += 1
        for k in range(indptr[t], indptr[t + 1]):
            s = src[k]
            if not seen[s]:
                seen[s] = True
                order[tail] = s
                tail += 1
    for s in range(n_s):
        if not seen[s]:
            order[tail] = s
            tail += 1
    return order


BAND_NATS = 512.0
"""Width of the bands of the exponent cache of :func:`soft_vi_sweeps` [nats]."""
_NO_BAND = np.iinfo(np.int64).min  # the band of a state whose value is -inf


@_jit
def _cache(x: float) -> tuple[int, float]:
    """(band b, mantissa e) with x = BAND_NATS b + log e, e in [1, e^BAND_NATS)."""
    if x == -np.inf:
        return _NO_BAND, 0.0
    b = int(math.floor(x / BAND_NATS))
    return b, math.exp(x - BAND_NATS * b)


@_jit
def _band_logsumexp(row: IntArray, band: IntArray, mant: FloatArray, drop: float) -> float:
    """log sum_a exp(x[row[a]]) from the exponent cache (band, mant) of x; -inf if all are.

    One pass: the sum is kept in units of the highest band B seen so far; terms of
    band B - 1 count times ``drop = e^-BAND_NATS``, lower ones are below e^-BAND_NATS
    of the largest term and are dropped."""
    top = _NO_BAND
    acc = 0.0
    for a in range(row.shape[0]):
        t = row[a]
        b = band[t]
        if b == top:
            acc += mant[t]
        elif b > top:
            acc = acc * drop if b == top + 1 else 0.0
            acc += mant[t]
            top = b
        elif b == top - 1:
            acc += mant[t] * drop
    if top == _NO_BAND:
        return -np.inf
    return BAND_NATS * top + math.log(acc)


@_jit
def soft_vi_sweeps(
    next_state: IntArray,
    r: FloatArray,
    target: int,
    gamma: float,
    v: FloatArray,
    order: IntArray,
    tol: float,
    max_sweeps: int,
) -> int:
    """Gauss-Seidel sweeps of ``V(s) = r(s) + logsumexp_a gamma V(s'_a)`` in ``order``,
    in place on ``v``, until a sweep changes no value by more than ``tol`` [nats].

    ``v`` may hold -inf (no path known yet); ``V(target) = r(target)``. Each state
    keeps ``exp(gamma V)`` as a band and a mantissa (:func:`_cache`), so an update
    costs one exp and one log, not one exp per action, and is exact for any range
    of values. After the first sweep a state is updated only if one of its
    successors (itself included) has changed by more than ``tol / 8`` since its
    last update (the others cannot move by more than that: log-sum-exp is
    1-Lipschitz).
    Returns the number of sweeps.
    """
    n_s, n_a = next_state.shape
    v[target] = r[target]
    band = np.empty(n_s, np.int64)
    mant = np.empty(n_s)
    for s in range(n_s):
        band[s], mant[s] = _cache(gamma * v[s])
    drop = math.exp(-BAND_NATS)
    moved = tol / 8.0
    changed = np.zeros(n_s, np.int64)  # clock of the last change > moved
    updated = np.zeros(n_s, np.int64)  # clock of the last update
    clock = 1
    for sweep in range(1, max_sweeps + 1):
        delta = 0.0
        for k in range(n_s):
            s = order[k]
            if s == target:
                continue
            if sweep > 1:
                since = updated[s]
                stale = False
                for a in range(n_a):  # >=: s itself, a move off the edge stays
                    if changed[next_state[s, a]] >= since:
                        stale = True
                        break
                if not stale:
                    continue
            lse = _band_logsumexp(next_state[s], band, mant, drop)
            if lse == -np.inf:
                continue
            new = r[s] + lse
            old = v[s]
            d = abs(new - old) if old != -np.inf else np.inf
            clock += 1
            updated[s] = clock
            if d > moved:
                changed[s] = clock
                if d > delta:
                    delta = d
            v[s] = new
            band[s], mant[s] = _cache(gamma * new)
        if delta < tol:
            return sweep
    return max_sweeps


@_jit
def soft_q(next_state: IntArray, r: FloatArray, v: FloatArray, target: int, gamma: float,
           q: FloatArray) -> None:  # fmt: skip
    """``Q(s, a) = r(s) + gamma V(s'_a)``, ``Q(target, .) = r(target)``, into ``q`` (S, A)."""
    n_s, n_a = next_state.shape
    for s in range(n_s):
        for a in range(n_a):
            q[s, a] = r[s] + gamma * v[next_state[s, a]]
    for a in range(n_a):
        q[target, a] = r[target]


@_jit
def soft_policy(next_state: IntArray, v: FloatArray, gamma: float, pi: FloatArray) -> None:
    """``pi(a|s) = softmax_a gamma V(s'_a)`` (= exp(Q - V), normalised) into ``pi`` (S, A),
    one exp per state (the exponent cache of :func:`soft_vi_sweeps`)."""
    n_s, n_a = next_state.shape
    band = np.empty(n_s, np.int64)
    mant = np.empty(n_s)
    for s in range(n_s):
        band[s], mant[s] = _cache(gamma * v[s])
    drop = math.exp(-BAND_NATS)
    for s in range(n_s):
        top = _NO_BAND
        for a in range(n_a):
            b = band[next_state[s, a]]
            if b > top:
                top = b
        acc = 0.0
        for a in range(n_a):
            t = next_state[s, a]
            b = band[t]
            e = mant[t] if b == top else (mant[t] * drop if b == top - 1 else 0.0)
            pi[s, a] = e
            acc += e
        for a in range(n_a):
            pi[s, a] /= acc


@_jit
def visitation_push(
    next_state: IntArray,
    v: FloatArray,
    gamma: float,
    d0: FloatArray,
    target: int,
    order: IntArray,
    tol: float,
    max_sweeps: int,
    mu: FloatArray,
    res: FloatArray,
) -> int:
    """Expected visits ``mu = d0 + P^T mu`` under the soft policy of ``v``, into ``mu``.

    Gauss-Seidel in push form: ``res`` holds the mass still to be moved (``d0`` at
    first); a state in ``order`` (upstream first) adds its residual to ``mu`` and
    passes it on along ``pi(a|s) = softmax_a gamma V(s'_a)`` (from the exponent
    cache, one exp per state). The target absorbs. Residuals below
    ``tol * mass / (2 S)`` wait (they add up to at most half the tolerance), so a
    sweep touches only the states that mass reaches. Stops when the mass not yet at
    the target is below ``tol`` times the start mass. Returns the number of sweeps.
    """
    n_s, n_a = next_state.shape
    band = np.empty(n_s, np.int64)
    mant = np.empty(n_s)
    for s in range(n_s):
        band[s], mant[s] = _cache(gamma * v[s])
    drop = math.exp(-BAND_NATS)
    total = 0.0
    for s in range(n_s):
        mu[s] = 0.0
        res[s] = d0[s]
        total += d0[s]
    small = tol * total / (2.0 * n_s)
    for sweep in range(1, max_sweeps + 1):
        for k in range(n_s):
            s = order[k]
            m = res[s]
            if m <= small:
                continue
            res[s] = 0.0
            mu[s] += m
            if s == target:
                continue
            top = _NO_BAND
            for a in range(n_a):
                b = band[next_state[s, a]]
                if b > top:
                    top = b
            z = 0.0
            for a in range(n_a):
                t = next_state[s, a]
                b = band[t]
                if b == top:
                    z += mant[t]
                elif b == top - 1:
                    z += mant[t] * drop
            f = m / z
            for a in range(n_a):
                t = next_state[s, a]
                b = band[t]
                if b == top:
                    res[t] += f * mant[t]
                elif b == top - 1:
                    res[t] += f * mant[t] * drop
        if total - mu[target] - res[target] < tol * total:
            mu[target] += res[target]
            res[target] = 0.0
            return sweep
    mu[target] += res[target]
    res[target] = 0.0
    return max_sweeps


# -- reward net (eq. 1): one-hot input, 16 ReLU, 8 ReLU, 1 tanh ---------------------------


@_jit
def _hidden(
    w1: F32Array, b1: F32Array, w2: F32Array, b2: F32Array, s: int, a1: F32Array, a2: F32Array
) -> None:
    """The two ReLU layers of state s into a1 (h1,) and a2 (h2,); the loops run over
    the contiguous axis (one vector register for h2 = 8), no reassociation."""
    h1 = a1.shape[0]
    h2 = a2.shape[0]
    zero = np.zeros(1, a1.dtype)[0]
    for j in range(h2):
        a2[j] = b2[j]
    for i in range(h1):
        x = w1[s, i] + b1[i]
        if x < 0:
            x = zero
        a1[i] = x
        for j in range(h2):
            a2[j] += x * w2[i, j]
    for j in range(h2):
        if a2[j] < 0:
            a2[j] = 0


@_jit
def net_forward(
    w1: F32Array, b1: F32Array, w2: F32Array, b2: F32Array, w3: F32Array, b3: F32Array,
    g: F32Array,
) -> None:  # fmt: skip
    """g(s) for every state s, into ``g`` (S,); W1 (S, h1) is the embedding of the one-hot input."""
    n_s, h1 = w1.shape
    a1 = np.empty(h1, w1.dtype)
    a2 = np.empty(w2.shape[1], w1.dtype)
    for s in range(n_s):
        _hidden(w1, b1, w2, b2, s, a1, a2)
        z = b3[0]
        for j in range(a2.shape[0]):
            z += a2[j] * w3[j]
        g[s] = np.tanh(z)


@_jit
def net_backward(
    w1: F32Array, b1: F32Array, w2: F32Array, b2: F32Array, w3: F32Array,
    dz: F32Array, d_w1: F32Array, d_b1: F32Array, d_w2: F32Array, d_b2: F32Array,
    d_w3: F32Array, d_b3: F32Array,
) -> None:  # fmt: skip
    """Back-propagate ``dz`` (S,), the gradient on the output layer's pre-activation
    (before the tanh), into the ``d_*`` arrays (overwritten)."""
    n_s, h1 = w1.shape
    h2 = w2.shape[1]
    # float64 accumulators: the sums run over every state
    acc_b1 = np.zeros(h1)
    acc_w2 = np.zeros((h1, h2))
    acc_b2 = np.zeros(h2)
    acc_w3 = np.zeros(h2)
    acc_b3 = 0.0
    a1 = np.empty(h1, w1.dtype)
    a2 = np.empty(h2, w1.dtype)
    dz2 = np.empty(h2, w1.dtype)
    zero = np.zeros(1, w1.dtype)[0]
    for s in range(n_s):
        _hidden(w1, b1, w2, b2, s, a1, a2)
        dz3 = dz[s]
        acc_b3 += dz3
        for j in range(h2):
            acc_w3[j] += dz3 * a2[j]
            dz2[j] = dz3 * w3[j] if a2[j] > 0 else 0
            acc_b2[j] += dz2[j]
        for i in range(h1):
            x = zero
            if a1[i] > 0:
                for j in range(h2):
                    acc_w2[i, j] += a1[i] * dz2[j]
                    x += w2[i, j] * dz2[j]
            d_w1[s, i] = x
            acc_b1[i] += x
    d_b1[:] = acc_b1
    d_w2[:] = acc_w2
    d_b2[:] = acc_b2
    d_w3[:] = acc_w3
    d_b3[0] = acc_b3
