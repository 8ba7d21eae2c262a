"""The reward net r = g(f, theta) of eq. (1), in NumPy.

One-hot state features -> 16 ReLU -> 8 ReLU -> 1 tanh. With one-hot input the
first layer's product ``f @ W1`` is a row lookup, so ``W1`` is an embedding table
of shape (S, 16) and the net is evaluated for all S states at once.

PyTorch is not used: the net is tiny and it would add about a GB to every install.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

F32 = np.float32
Params = dict[str, NDArray[np.float32]]


@dataclass(frozen=True)
class RewardNetConfig:
    hidden: tuple[int, int] = (16, 8)
    init_scale: float = 1.0  # multiplies He-normal initialisation


def init_params(
    n_states: int, rng: np.random.Generator, cfg: RewardNetConfig = RewardNetConfig()
) -> Params:
    """He-normal hidden weights, zero output weights and biases.

    W1 is the (S, h1) embedding of the one-hot input.
    """
    h1, h2 = cfg.hidden
    s = cfg.init_scale
    return {
        # fan-in of the one-hot layer is 1 active input
        "W1": (s * rng.standard_normal((n_states, h1)) * np.sqrt(2.0)).astype(F32),
        "b1": np.zeros(h1, F32),
        "W2": (s * rng.standard_normal((h1, h2)) * np.sqrt(2.0 / h1)).astype(F32),
        "b2": np.zeros(h2, F32),
        # Zero output weights: the initial reward is g = 0 everywhere, the same
        # uninformative start as the linear baseline's theta = 0 (and the mode of
        # the weight-decay prior); the hidden layers still start random.
        "W3": np.zeros(h2, F32),
        "b3": np.zeros(1, F32),
    }


def forward(params: Params) -> tuple[NDArray[np.float32], tuple[NDArray[np.float32], ...]]:
    """g for every state. Returns (S,) values in (-1, 1) and the cache for :func:`backward`.

    Compiled (:func:`cosurg.lfd._kernels.net_forward`), one state at a time: no
    (S, 16) temporaries. Float32 parameters give float32 values, float64 ones float64.
    """
    from cosurg.lfd import _kernels

    w1 = params["W1"]
    g = np.empty(w1.shape[0], w1.dtype)
    _kernels.net_forward(
        w1, params["b1"], params["W2"], params["b2"], params["W3"], params["b3"], g
    )
    return g, (g,)


def backward(
    params: Params,
    cache: tuple[NDArray[np.float32], ...],
    dg: NDArray[np.float32],
    inward: bool = False,
) -> Params:
    """Gradient of sum(dg * g) with respect to every parameter. dg: (S,).

    ``inward``: where ``dg`` pushes a state's g back towards 0 (``dg * g < 0``), pass
    it through the tanh with slope 1 instead of ``1 - g**2``, so that a saturated
    state still learns (see :mod:`cosurg.lfd.irl`); no longer the exact gradient.
    """
    from cosurg.lfd import _kernels

    (g,) = cache
    dt = params["W1"].dtype
    dg = np.asarray(dg, dt)
    slope = 1 - g * g
    if inward:
        slope = np.where(dg * g < 0, np.ones((), dt), slope)
    grads = {k: np.empty_like(v) for k, v in params.items()}
    _kernels.net_backward(
        params["W1"], params["b1"], params["W2"], params["b2"], params["W3"],
        (dg * slope).astype(dt), grads["W1"], grads["b1"], grads["W2"],
        grads["b2"], grads["W3"], grads["b3"],
    )  # fmt: skip
    return grads


class Adam:
    """Adam ascent on a parameter dict (Kingma & Ba 2015), in place."""

    def __init__(
        self, params: Params, lr: float, betas: tuple[float, float] = (0.9, 0.999)
    ) -> None:
        self.lr, (self.b1, self.b2) = lr, betas
        self.m = {k: np.zeros_like(v) for k, v in params.items()}
        self.v = {k: np.zeros_like(v) for k, v in params.items()}
        self.t = 0

    def ascend(self, params: Params, grads: Params) -> None:
        self.t += 1
        c1, c2 = 1 - self.b1**self.t, 1 - self.b2**self.t
        for k, g in grads.items():
            m, v = self.m[k], self.v[k]
            m *= self.b1
            m += (1 - self.b1) * g
            v *= self.b2
            v += (1 - self.b2) * g * g
            params[k] += (self.lr * (m / c1) / (np.sqrt(v / c2) + 1e-8)).astype(params[k].dtype)
