"""Human-motion prediction: the paper's adaptive filter (eq. 10-11) and a baseline.

Each axis has its own L-tap filter; ``predict`` iterates it k periods ahead as in
Algorithm 2, feeding each prediction back as the newest sample (eq. 10).

Sign of the update. The paper's eq. (11) defines eps = u_hat - u and adds
2 mu eps u; read literally that climbs the squared error and diverges. We use the
convergent LMS update w <- w + 2 mu (u - u_hat) x.

Step size. Plain LMS on absolute positions is stable only for mu < 1/||x||^2. The
paper's positions lie 250-380 mm from the robot origin, so ||x||^2 ~ L * 1e5 mm^2:
mu = 5e-5 diverges there within a few dozen periods, and any fixed mu is tied to
where the origin happens to be. The default variant, ``"increment_nlms"``, runs a
normalised LMS on the increments of the position (one period's displacement),

    w <- w + mu (u - u_hat) x / (eps + ||x||^2 + u^2),    0 < mu < 2.

Normalisation makes it stable by construction at any scale (the a-posteriori error
shrinks by |1 - mu ||x||^2 / (eps + ||x||^2 + u^2)| < 1), and increments make it
blind to the choice of origin. Including the target u in the normaliser (NLMS on
[x; u]) keeps a step in the input, such as the paper's 10 mm disturbance, from
throwing the weights: with ||x||^2 alone, a 10 mm jump after 0.1 mm steps moved the
10-step prediction by 1.8e5 mm; with it, by about 30 mm for one period (constant
velocity: 100 mm). The initial weights 1/L predict the mean of the last L
displacements, a smoothed constant-velocity extrapolation. Defaults (L = 8,
mu = 0.1, eps = 1e-4 mm^2) were chosen on the bundled demonstrations and a
minimum-jerk trace with 30 um tremor; ``benchmarks/bench_prediction.py`` measures
every variant against the constant-velocity baseline. Iterating any learned filter
m steps ahead can amplify (a recursion with sum |w_i| > 1); NLMS bounds the
adaptation, not that gain, so the benchmark checks the 10-step error.

Variants:
    ``"plain"``: the paper's form (absolute positions, step 2 mu, sign corrected).
    ``"nlms"``: normalised LMS on absolute positions.
    ``"increment_nlms"``: normalised LMS on increments (default).

Non-finite input: a NaN or infinite coordinate is replaced by the last finite value
of that coordinate, so it neither moves the state nor reaches the weights; a sample
that arrives before any finite one is ignored.

The state is float64 arrays allocated at construction; ``update`` and
``predict_into`` run compiled kernels on them (``cosurg.control._kernels``, the
same loops in the same operation order as a pure-Python filter, so the same bits)
and create no arrays. The controller runs the same kernels inside its tick kernel.
numba is imported when the first :class:`LMSPredictor` is constructed, and each
kernel is compiled (or loaded from the cache) on its first call.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

from cosurg._exports import lazy_module
from cosurg.errors import ConfigError, CosurgError

FloatArray = NDArray[np.float64]
Variant = Literal["plain", "nlms", "increment_nlms"]
VARIANTS: tuple[str, ...] = ("plain", "nlms", "increment_nlms")
#: Default step size per variant. 1e-7 keeps "plain" stable for ||x||^2 < 1e7 mm^2.
DEFAULT_MU = {"plain": 1e-7, "nlms": 0.1, "increment_nlms": 0.1}


kernels = lazy_module("cosurg.control._kernels")


class Predictor(Protocol):
    """What the controller needs from a motion predictor (positions in mm)."""

    def update(self, position: Sequence[float] | FloatArray) -> None: ...

    def predict(self, k: int) -> FloatArray: ...

    def predict_into(self, out: FloatArray) -> FloatArray: ...

    def reset(self) -> None: ...


@dataclass(frozen=True)
class LMSConfig:
    """Settings of :class:`LMSPredictor`.

    Attributes:
        taps: L, filter taps per axis.
        variant: ``"increment_nlms"`` (default), ``"nlms"`` or ``"plain"``.
        mu: step size; ``DEFAULT_MU[variant]`` if None. Must lie in (0, 2) for the
            normalised variants.
        eps: regularisation of the normalised step [mm^2].
    """

    taps: int = 8
    variant: Variant = "increment_nlms"
    mu: float | None = None
    eps: float = 1e-4

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ConfigError(f"lms variant: expected one of {VARIANTS}, got {self.variant!r}")
        if not (isinstance(self.taps, int) and not isinstance(self.taps, bool) and self.taps >= 1):
            raise ConfigError(f"lms taps: expected an integer >= 1, got {self.taps!r}")
        mu = self.step_size
        normalised = self.variant != "plain"
        if not (math.isfinite(mu) and mu > 0.0 and (mu < 2.0 or not normalised)):
            bound = "0 < mu < 2" if normalised else "mu > 0"
            raise ConfigError(f"lms mu: expected {bound} for {self.variant!r}, got {mu}")
        if not (isinstance(self.eps, int | float) and math.isfinite(self.eps) and self.eps > 0.0):
            raise ConfigError(f"lms eps: expected a finite value > 0, got {self.eps!r}")

    @property
    def step_size(self) -> float:
        """mu, or the variant's default when ``mu`` is None."""
        return DEFAULT_MU[self.variant] if self.mu is None else float(self.mu)


class LMSState(NamedTuple):
    """The filter's state arrays, filled in place and never rebound (the tick kernel
    runs on them).

    Attributes:
        w: (3, L) weights, w_1 (newest sample) first.
        x: (3, L) regressor, newest first.
        last: (3,) the last finite position [mm].
        samples: (1,) int64, samples taken since the last reset.
        window: (3, L) scratch of the prediction.
    """

    w: FloatArray
    x: FloatArray
    last: FloatArray
    samples: NDArray[np.int64]
    window: FloatArray


class LMSPredictor:
    """Adaptive-filter predictor of the operator's position (Sec. III-A).

    Args:
        config: taps, variant, step size and regularisation; ``LMSConfig()`` if omitted.

    Attributes:
        state: the filter's arrays (:class:`LMSState`), public so that the
            controller's compiled tick can run the same filter on them.
    """

    def __init__(self, config: LMSConfig | None = None) -> None:
        self.config = cfg = config if config is not None else LMSConfig()
        taps = cfg.taps
        self.taps, self.mu, self.variant, self.eps = taps, cfg.step_size, cfg.variant, cfg.eps
        self._normalised = cfg.variant != "plain"
        self._increments = cfg.variant == "increment_nlms"
        self.state = LMSState(
            w=np.empty((3, taps)),
            x=np.empty((3, taps)),
            last=np.empty(3),
            samples=np.zeros(1, dtype=np.int64),
            window=np.empty((3, taps)),
        )
        self._w, self._x, self._last, self._count, self._window = self.state
        kernels()  # import numba now, not in the first update
        self.reset()

    def reset(self) -> None:
        """Forget all samples and return the weights to 1/L."""
        self._w[:] = 1.0 / self.taps
        self._x[:] = 0.0
        self._last[:] = 0.0
        self._count[0] = 0

    @property
    def n_samples(self) -> int:
        """Number of samples taken since the last reset."""
        return int(self._count[0])

    @property
    def weights(self) -> FloatArray:
        """(3, L) current weights, w_1 (newest sample) first."""
        return self._w.copy()

    def update(self, position: Sequence[float] | FloatArray) -> None:
        """Take the position of this period and adapt the weights (eq. 11, sign corrected).

        For each axis (``_kernels.lms_update``): u = p - p_last (increments) or p;
        u_hat = w . x (eq. 10, k = 1); w += mu (u - u_hat) x / (eps + ||x||^2 + u^2)
        (normalised; 2 mu (u - u_hat) x for ``"plain"``); x shifts in u. The
        normaliser uses the energy of [x; u], not x alone: a jump in the input (a
        large u after small x) then moves the weights by O(mu), not O(mu |u| / ||x||).

        Args:
            position: (3,) operator position [mm].
        """
        kernels().lms_update(
            self._w,
            self._x,
            self._last,
            self._count,
            float(position[0]),
            float(position[1]),
            float(position[2]),
            self.mu,
            self.eps,
            self._normalised,
            self._increments,
        )

    def predict_into(self, out: FloatArray) -> FloatArray:
        """Fill ``out`` with the positions of the next m periods (Algorithm 2, eq. 10).

        Args:
            out: (m, 3) float64 array, overwritten.

        Returns:
            ``out``.
        """
        if self._count[0] == 0:
            raise CosurgError("LMSPredictor: predict called before any finite update(position)")
        kernels().lms_predict(self._w, self._x, self._last, self._window, self._increments, out)
        return out

    def predict(self, k: int) -> FloatArray:
        """(k, 3) predicted positions [mm] for the next k periods."""
        return self.predict_into(np.empty((k, 3)))


class ConstantVelocityPredictor:
    """Baseline: extrapolate the last displacement, p(t + k) = p(t) + k (p(t) - p(t - 1)).

    Non-finite coordinates are replaced by the last finite ones, as in
    :class:`LMSPredictor`.
    """

    def __init__(self) -> None:
        self._last = [0.0, 0.0, 0.0]
        self._vel = [0.0, 0.0, 0.0]
        self.n_samples = 0

    def reset(self) -> None:
        """Forget all samples."""
        for a in range(3):
            self._last[a] = self._vel[a] = 0.0
        self.n_samples = 0

    def update(self, position: Sequence[float] | FloatArray) -> None:
        """Take the position of this period [mm], (3,)."""
        if self.n_samples == 0 and not all(math.isfinite(position[a]) for a in range(3)):
            return
        for a in range(3):
            p = float(position[a])
            if not math.isfinite(p):
                p = self._last[a]
            if self.n_samples:
                self._vel[a] = p - self._last[a]
            self._last[a] = p
        self.n_samples += 1

    def predict_into(self, out: FloatArray) -> FloatArray:
        """Fill (m, 3) ``out`` with the next m positions [mm]; returns ``out``."""
        if self.n_samples == 0:
            raise CosurgError(
                "ConstantVelocityPredictor: predict called before any finite update(position)"
            )
        for a in range(3):
            p, v = self._last[a], self._vel[a]
            for k in range(out.shape[0]):
                p += v
                out[k, a] = p
        return out

    def predict(self, k: int) -> FloatArray:
        """(k, 3) predicted positions [mm] for the next k periods."""
        return self.predict_into(np.empty((k, 3)))
