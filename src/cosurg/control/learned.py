"""``"learned:FILE"``: an arbitration policy learned on ``cosurg/Arbitration-v0``, in NumPy.

The policy is a small MLP (trained with Stable-Baselines3, exported with
:func:`export_sb3`, or written by hand with :func:`save_policy`) stored in an ``.npz``
file. In the control tick it runs with NumPy on buffers allocated when the policy is
built: no torch, no allocation (see ``benchmarks/bench_rl.py``'s tick figures).

**What the policy sees.** An arbitration is called once per tick as
``update(alpha, e_deg, l_mm, d_mm)`` (the :class:`~cosurg.control.arbitration.Arbitration`
protocol), so a learned arbitration can use those values, their history and the time
only. Its observation at tick k is :func:`features_into` of the values of tick k-1 (and
k-2, for the rates) and of alpha_{k-1}: the policy decides alpha_k from what was known
at the start of tick k, exactly as an agent of ``cosurg/Arbitration-v0`` does (the
environment acts before the tick), so a policy behaves the same in the environment and
in a trial, tick for tick. The features (each clipped to [-1, 1]):

===  ==========================================  ======================
#    feature                                     scale
===  ==========================================  ======================
0    e_theta (direction error)                   e / 90 deg - 1
1    l (predicted step over the horizon)         l / 5 mm - 1
2    d (distance to the planned path)            d / 1 mm - 1
3    alpha                                       2 alpha - 1
4    rate of d                                   (d - d') / dt / 20 mm/s
5    rate of l                                   (l - l') / dt / 100 mm/s
6    rate of e_theta                             (e - e') / dt / 1000 deg/s
7    time                                        2 t / time_limit_s - 1
===  ==========================================  ======================

The path progress and the hand's own speed are not among them: the arbitration is not
told them (the predicted step l is the speed the tick knows). Time counts the calls of
``update`` since ``initial_alpha`` (held ticks do not call it).

**Action.** The MLP's output a is clipped to [-1, 1]; ``"delta"``:
alpha <- clip(alpha + a * max_delta_alpha, alpha_min, alpha_max); ``"absolute"``:
alpha <- clip((a + 1) / 2, alpha_min, alpha_max). A NaN output keeps alpha.

File format (``FORMAT_VERSION`` 1): ``W0, b0, W1, b1, ...`` (layer i maps
``W_i.shape[1]`` inputs to ``W_i.shape[0]`` outputs; the last layer has one output),
``activation`` (``"tanh"`` or ``"relu"``, after every layer but the last), ``action``,
``max_delta_alpha``, ``period_s``, ``time_limit_s``, optional ``obs_mean``, ``obs_var``,
``clip_obs``, ``obs_eps`` (a ``VecNormalize``'s observation statistics), ``version``.
"""

from __future__ import annotations

import functools
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cosurg.control.arbitration import ArbitrationConfig, clip_alpha
from cosurg.errors import ConfigError

FloatArray = NDArray[np.float64]

FORMAT_VERSION = 1
N_FEATURES = 8
ACTIONS = ("delta", "absolute")
ACTIVATIONS = ("tanh", "relu")

E_SCALE_DEG = 90.0
L_SCALE_MM = 5.0
D_SCALE_MM = 1.0
D_RATE_SCALE_MM_S = 20.0
L_RATE_SCALE_MM_S = 100.0
E_RATE_SCALE_DEG_S = 1000.0


def _c(v: float) -> float:
    return -1.0 if not v >= -1.0 else 1.0 if v > 1.0 else v  # NaN -> -1


def features_into(
    out: FloatArray,
    alpha: float,
    e_deg: float,
    l_mm: float,
    d_mm: float,
    e_prev: float,
    l_prev: float,
    d_prev: float,
    t_s: float,
    period_s: float,
    time_limit_s: float,
) -> FloatArray:
    """Fill ``out`` (N_FEATURES,) with the policy's observation (see the module docstring).

    Args:
        out: (8,) buffer, written in place and returned.
        alpha: current dominance factor.
        e_deg, l_mm, d_mm: the last tick's e_theta [deg], l [mm], d [mm].
        e_prev, l_prev, d_prev: the same one tick earlier.
        t_s: time of the tick being decided [s].
        period_s: control period [s].
        time_limit_s: the trial's time limit [s].
    """
    out[0] = _c(e_deg / E_SCALE_DEG - 1.0)
    out[1] = _c(l_mm / L_SCALE_MM - 1.0)
    out[2] = _c(d_mm / D_SCALE_MM - 1.0)
    out[3] = _c(2.0 * alpha - 1.0)
    out[4] = _c((d_mm - d_prev) / period_s / D_RATE_SCALE_MM_S)
    out[5] = _c((l_mm - l_prev) / period_s / L_RATE_SCALE_MM_S)
    out[6] = _c((e_deg - e_prev) / period_s / E_RATE_SCALE_DEG_S)
    out[7] = _c(2.0 * t_s / time_limit_s - 1.0)
    return out


def apply_action(
    alpha: float, a: float, action: str, max_delta_alpha: float, lo: float, hi: float
) -> float:
    """The new alpha from the current one and the policy's output ``a`` (clipped to [-1, 1])."""
    if a != a:  # NaN: keep alpha
        return clip_alpha(alpha, lo, hi)
    a = -1.0 if a < -1.0 else 1.0 if a > 1.0 else a
    if action == "delta":
        return clip_alpha(clip_alpha(alpha, lo, hi) + a * max_delta_alpha, lo, hi)
    return clip_alpha(0.5 * (a + 1.0), lo, hi)


# -- the file ----------------------------------------------------------------------------


def save_policy(
    path: str | os.PathLike[str],
    weights: list[FloatArray],
    biases: list[FloatArray],
    *,
    activation: str = "tanh",
    action: str = "delta",
    max_delta_alpha: float = 0.05,
    period_s: float = 0.01,
    time_limit_s: float = 30.0,
    obs_mean: FloatArray | None = None,
    obs_var: FloatArray | None = None,
    clip_obs: float = 10.0,
    obs_eps: float = 1e-8,
) -> Path:
    """Write a policy file (validated by loading it back); returns its path."""
    p = Path(path)
    arrays: dict[str, Any] = {}
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        arrays[f"W{i}"] = np.asarray(w, dtype=np.float64)
        arrays[f"b{i}"] = np.asarray(b, dtype=np.float64)
    arrays.update(
        activation=np.array(activation), action=np.array(action),
        max_delta_alpha=np.array(float(max_delta_alpha)), period_s=np.array(float(period_s)),
        time_limit_s=np.array(float(time_limit_s)), version=np.array(FORMAT_VERSION),
        clip_obs=np.array(float(clip_obs)), obs_eps=np.array(float(obs_eps)),
    )  # fmt: skip
    if obs_mean is not None or obs_var is not None:
        arrays["obs_mean"] = np.asarray(obs_mean, dtype=np.float64)
        arrays["obs_var"] = np.asarray(obs_var, dtype=np.float64)
    p.parent.mkdir(parents=True, exist_ok=True)
    with open(p, "wb") as f:  # np.savez would append ".npz" to other names
        np.savez(f, **arrays)
    load_policy(p)
    return p


class PolicyFile:
    """A loaded, validated policy file (read-only arrays)."""

    def __init__(self, path: Path, data: dict[str, np.ndarray]) -> None:
        def bad(what: str) -> ConfigError:
            return ConfigError(f"learned arbitration file {str(path)!r}: {what}")

        if int(data.get("version", -1)) != FORMAT_VERSION:
            raise bad(f"expected format version {FORMAT_VERSION}, got {data.get('version')!r}")
        self.path = path
        self.weights: list[FloatArray] = []
        self.biases: list[FloatArray] = []
        n_in = N_FEATURES
        i = 0
        while f"W{i}" in data:
            w, b = np.asarray(data[f"W{i}"], float), np.asarray(data.get(f"b{i}"), float)
            if w.ndim != 2 or w.shape[1] != n_in or b.shape != (w.shape[0],):
                raise bad(
                    f"layer {i}: expected W{i} (n, {n_in}) and b{i} (n,), got "
                    f"{w.shape} and {b.shape}"
                )
            if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
                raise bad(f"layer {i}: weights must be finite")
            self.weights.append(w)
            self.biases.append(b)
            n_in = w.shape[0]
            i += 1
        if i == 0 or n_in != 1:
            raise bad("expected layers W0, b0, ... ending in one output")
        self.activation = str(data.get("activation"))
        self.action = str(data.get("action"))
        if self.activation not in ACTIVATIONS:
            raise bad(f"activation: expected one of {ACTIVATIONS}, got {self.activation!r}")
        if self.action not in ACTIONS:
            raise bad(f"action: expected one of {ACTIONS}, got {self.action!r}")
        vals = {}
        for k in ("max_delta_alpha", "period_s", "time_limit_s", "clip_obs", "obs_eps"):
            v = float(data.get(k, math.nan))
            if not (math.isfinite(v) and v > 0.0):
                raise bad(f"{k}: expected a finite value > 0, got {v}")
            vals[k] = v
        self.max_delta_alpha, self.period_s = vals["max_delta_alpha"], vals["period_s"]
        self.time_limit_s, self.clip_obs = vals["time_limit_s"], vals["clip_obs"]
        self.obs_mean: FloatArray | None = None
        self.obs_inv_std: FloatArray | None = None
        if "obs_mean" in data:
            mean, var = np.asarray(data["obs_mean"], float), np.asarray(data["obs_var"], float)
            if mean.shape != (N_FEATURES,) or var.shape != (N_FEATURES,) or np.any(var < 0):
                raise bad(f"obs_mean, obs_var: expected ({N_FEATURES},), var >= 0")
            self.obs_mean = mean
            self.obs_inv_std = 1.0 / np.sqrt(var + vals["obs_eps"])
        for a in (*self.weights, *self.biases):
            a.flags.writeable = False


@functools.lru_cache(maxsize=16)
def _load_cached(path: str, mtime_ns: int, size: int) -> PolicyFile:
    del mtime_ns, size  # part of the cache key only
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as err:
        raise ConfigError(
            f"learned arbitration file {path!r}: cannot read a policy .npz ({err})"
        ) from err
    return PolicyFile(p, data)


def load_policy(path: str | os.PathLike[str]) -> PolicyFile:
    """Load and validate a policy file (cached while the file is unchanged).

    Raises:
        ConfigError: the file is missing, unreadable or not a valid policy.
    """
    p = Path(path)
    if not str(path):
        raise ConfigError("learned arbitration: expected 'learned:FILE' with a policy file")
    try:
        st = p.stat()
    except OSError as err:
        raise ConfigError(f"learned arbitration file {str(p)!r}: {err.strerror}") from err
    if not p.is_file():
        raise ConfigError(f"learned arbitration file {str(p)!r}: not a file")
    return _load_cached(str(p.resolve()), st.st_mtime_ns, st.st_size)


# -- the arbitration -----------------------------------------------------------------------


class MLP:
    """The policy network evaluated with NumPy on preallocated buffers.

    ``__call__(x)`` with ``x`` (N_FEATURES,) float64 returns the output as a float and
    allocates nothing (``matmul``/``add``/``tanh`` with ``out=``).
    """

    def __init__(self, policy: PolicyFile) -> None:
        self.policy = policy
        self._layers = [
            (w, b, np.zeros(w.shape[0])) for w, b in zip(policy.weights, policy.biases, strict=True)
        ]
        self._x = np.zeros(N_FEATURES)
        self._relu = policy.activation == "relu"

    def __call__(self, features: FloatArray) -> float:
        x = self._x
        np.copyto(x, features)
        pol = self.policy
        if pol.obs_mean is not None and pol.obs_inv_std is not None:
            np.subtract(x, pol.obs_mean, out=x)
            np.multiply(x, pol.obs_inv_std, out=x)
            np.clip(x, -pol.clip_obs, pol.clip_obs, out=x)
        h = x
        last = len(self._layers) - 1
        for i, (w, b, out) in enumerate(self._layers):
            np.matmul(w, h, out=out)
            np.add(out, b, out=out)
            if i < last:
                if self._relu:
                    np.maximum(out, 0.0, out=out)
                else:
                    np.tanh(out, out=out)
            h = out
        return float(h[0])


class LearnedArbitration:
    """``"learned:FILE"``: alpha from the exported policy in ``FILE`` (module docstring).

    Args:
        config: the arbitration settings (``alpha``: the start; ``alpha_min``,
            ``alpha_max``: the clip).
        file: the policy file (.npz).
    """

    name = "learned"
    rule_index = -1

    def __init__(self, config: ArbitrationConfig, file: str) -> None:
        self.policy = load_policy(file)
        self.file = file
        self._mlp = MLP(self.policy)
        self._lo, self._hi = float(config.alpha_min), float(config.alpha_max)
        self._alpha0 = clip_alpha(config.alpha, self._lo, self._hi)
        self._f = np.zeros(N_FEATURES)
        self.initial_alpha()

    @staticmethod
    def check(file: str) -> None:
        """Raise :class:`ConfigError` unless ``file`` is a valid policy file."""
        load_policy(file)

    def initial_alpha(self) -> float:
        """Alpha at the start of a trial; also forgets the previous trial's history."""
        self._k = 0
        self._e = self._l = self._d = 0.0
        self._e1 = self._l1 = self._d1 = 0.0
        return self._alpha0

    def update(self, alpha: float, e_deg: float, l_mm: float, d_mm: float) -> float:
        pol = self.policy
        f = features_into(
            self._f, alpha, self._e, self._l, self._d, self._e1, self._l1, self._d1,
            self._k * pol.period_s, pol.period_s, pol.time_limit_s,
        )  # fmt: skip
        a = self._mlp(f)
        new = apply_action(alpha, a, pol.action, pol.max_delta_alpha, self._lo, self._hi)
        self._e1, self._l1, self._d1 = self._e, self._l, self._d
        self._e, self._l, self._d = float(e_deg), float(l_mm), float(d_mm)
        self._k += 1
        return new


# -- export from Stable-Baselines3 -----------------------------------------------------------


def export_sb3(model: Any, path: str | os.PathLike[str], env: Any) -> Path:
    """Export a Stable-Baselines3 PPO/A2C ``MlpPolicy`` trained on ``Arbitration-v0``.

    Args:
        model: the trained model (its policy's actor MLP and action head are exported;
            a ``VecNormalize`` on its env contributes its observation statistics).
        path: the .npz file to write.
        env: the (unwrapped) :class:`~cosurg.task.arbitration_env.ArbitrationEnv` it was
            trained on (action type, max_delta_alpha, period and time limit).

    Raises:
        ConfigError: the policy is not a plain MLP with tanh or ReLU activations.
    """
    import torch.nn as nn

    policy = model.policy
    weights, biases = [], []
    act: str | None = None
    for m in policy.mlp_extractor.policy_net:
        if isinstance(m, nn.Linear):
            weights.append(m.weight.detach().cpu().numpy().astype(np.float64))
            biases.append(m.bias.detach().cpu().numpy().astype(np.float64))
        elif isinstance(m, nn.Tanh | nn.ReLU):
            name = "tanh" if isinstance(m, nn.Tanh) else "relu"
            if act not in (None, name):
                raise ConfigError("export_sb3: mixed activations are not supported")
            act = name
        else:
            raise ConfigError(f"export_sb3: unsupported layer {type(m).__name__}")
    head = policy.action_net
    weights.append(head.weight.detach().cpu().numpy().astype(np.float64))
    biases.append(head.bias.detach().cpu().numpy().astype(np.float64))
    kw: dict[str, Any] = {}
    vn = model.get_vec_normalize_env()
    if vn is not None and vn.norm_obs:
        kw.update(
            obs_mean=vn.obs_rms.mean,
            obs_var=vn.obs_rms.var,
            clip_obs=vn.clip_obs,
            obs_eps=vn.epsilon,
        )
    return save_policy(
        path, weights, biases, activation=act or "tanh", action=env.action_type,
        max_delta_alpha=env.max_delta_alpha, period_s=env.config.period_s,
        time_limit_s=env.config.time_limit_s, **kw,
    )  # fmt: skip
