"""Simulated participants: intermittent, delayed, tremulous operators (issue #5 §1).

A :class:`SimulatedParticipant` stands in for one of the paper's five novices
(Sec. IV-A). It is a behaviour model, not a scripted path. Each control period
it is given the measured tool position and returns a hand position in the task
frame [mm]:

1. **Delayed vision.** It sees the tool as it was ``delay_s`` ago (a ring
   buffer of past tool positions). An internal forward model (efference copy,
   as in Miall et al. 1993's Smith-predictor account) adds its intended hand
   motion over the delay, so it estimates the current tool as
   ``p_hat = tool(t - delay) + h_int(t) - h_int(t - delay)``. It assumes the tool
   moves like its hand: it does not know alpha, the autonomy, the disturbance or
   its own execution noise, and notices them only when their effect on the tool
   reaches it through the delay.
2. **Look-ahead.** It finds its closest point on the reference as it perceives
   it (:func:`perceived_path`: decimated to 1 mm and lightly smoothed, so that a
   recorded demonstration's jitter and dwell clusters do not trap it) and aims
   at the point ``lookahead_s * speed_mm_s`` further along. The wanted velocity
   is ``(aim - p_hat) / lookahead_s``: the preferred speed on the path, a little
   faster off it. When the target is within the look-ahead it plans a
   minimum-jerk reach that ends at rest on the target, so it slows down and
   settles there.
3. **Intermittent correction.** It re-plans only at discrete *onsets*. An onset
   comes at least ``refractory_s`` after the previous one, and only if the
   error of the intended plan exceeds a dead zone: when cruising, the miss
   ``|p_hat + v_plan * lookahead_s - aim|`` (about the lateral error plus the
   heading error times the look-ahead distance); when reaching, the predicted
   miss of the end point ``|p_hat + (h_end - h) - target|``. Between onsets the
   hand runs the last plan open-loop (it keeps its planned velocity), which
   gives human tracking its sub-movement structure. Each plan is a quintic
   (minimum jerk, Flash & Hogan 1985) from the current position, velocity and
   acceleration to the new velocity (cruise, over ``submovement_s``) or to rest
   on the target (reach, over ``max(submovement_s, 2 |D| / (v_along + v_pref/2))``),
   so a new sub-movement blends into the ongoing one.
4. **Noise.** Signal-dependent noise (Harris & Wolpert 1998): at each onset the
   *executed* plan gets the intended velocity (cruise) or displacement (reach)
   plus isotropic Gaussian noise with SD ``sdn_coef`` times its magnitude, so
   faster and larger moves are less accurate; the intended plan (the
   efference copy) stays noise-free. Physiological tremor: a narrow-band AR(2)
   process per axis (:func:`tremor_ar2`), centred at ``tremor_hz`` with quality
   factor ``tremor_q`` and started in its stationary distribution, scaled so that
   its 3-D RMS is ``tremor_rms_hand_mm * motion_scale``: the amplitude is
   specified at the hand, and the motion scale (default 0.2, issue #4 §3) brings
   it to the task frame. Tremor is added to the returned position only.

Parameters and their sources (``sample_participants`` draws them; "chosen"
means picked by us to give plausible behaviour, not taken from a measurement):

=====================  ===============  =============================================
parameter              range (P1..P5)   source
=====================  ===============  =============================================
delay_s                0.15 - 0.25 s    visuomotor feedback delay / reaction time of
                                        150-250 ms: Miall, Weir, Wolpert & Stein 1993
                                        (J Mot Behav 25:53, intermittency in manual
                                        tracking); Franklin & Wolpert 2011 (Neuron
                                        72:425). The range itself is issue #5's.
refractory_s           0.17 - 0.25 s    psychological refractory period / intermittent
                                        control: Craik 1947 (Br J Psychol 38:56),
                                        Welford 1952; Loram, Gollee, Lakie & Gawthrop
                                        2011 (J Physiol 589:307); Gawthrop, Loram,
                                        Lakie & Gollee 2011 (Biol Cybern 104:31). The
                                        range is issue #5's.
dead_zone_mm           0.3 - 0.9 mm     chosen (event threshold of intermittent
                                        control, Gawthrop et al. 2011; no value for
                                        this task in the literature).
sdn_coef               0.04 - 0.12      form from Harris & Wolpert 1998 (Nature
                                        394:780); the coefficient is chosen.
tremor_rms_hand_mm     0.05 - 0.20 mm   50-200 um RMS hand tremor: Wells, Yang,
                                        MacLachlan, Handa, Gehlbach & Riviere 2013
                                        (IEEE SMC, 3-D RMS 144 um holding still);
                                        Riviere, Rader & Khosla 1997 (EMBC, 49 um RMS
                                        holding still); Riviere, Rader & Thakor 1998.
tremor_hz              8 - 12 Hz        Elble & Koller 1990, "Tremor" (Johns Hopkins
                                        UP); Wells et al. 2013.
tremor_q               4 (fixed)        chosen: gives a -3 dB bandwidth of 2-3 Hz, a
                                        distinct spectral peak as in Wells et al. 2013.
speed_mm_s             12 - 22 mm/s     chosen (issue #5: a ~100 mm path in 5-10 s,
                                        so that the t = 3 s disturbance is mid-trial).
lookahead_s            0.35 - 0.6 s     chosen (preview time of a few hundred ms).
submovement_s          0.25 - 0.35 s    chosen, in the range of corrective
                                        sub-movement durations (Meyer et al. 1988,
                                        Psychol Rev 95:340; Miall et al. 1993).
motion_scale           0.2              issue #4 §3 (dVRK default scale).
=====================  ===============  =============================================

Of these citations, only the tremor figures of Wells et al. 2013 and Riviere et
al. 1997 were checked against their abstracts when this was written; the others
are given from the literature as commonly cited, for the form of the mechanism
and the order of magnitude, not for exact values.

Skill: ``sample_participants`` spreads a skill quantile ``q = (i + 0.5) / n``
over the participants (P1 best) and draws each skill-linked parameter (delay,
refractory, dead zone, signal-dependent noise, tremor amplitude) at quantile
``clip(q + N(0, 0.1), 0, 1)`` of its range (lower is better); speed, look-ahead,
sub-movement duration and tremor frequency are drawn uniformly, independent of
skill.

Timing: the delay is rounded to whole control periods (``read`` is assumed to
be called once per ``period_s``); the first sub-movement starts at the first
``read`` (the participant is ready at the start cue: no reaction time is added).

Non-finite tool readings (NaN or inf, e.g. a dropped sample) are treated as
not seen: the participant keeps the last valid reading in its delay line, so
its output stays finite.

Limitation: the participant assumes unit gain from hand to tool (its forward
model is direct teleoperation), and it does not adapt within a trial. With
alpha > 0 it moves its hand at its usual speed, so the tool's speed along the
path is (1 - alpha) times the hand's plus what the autonomy adds.

Cost: the per-tick behaviour is one compiled function
(:func:`cosurg.operators._kernels.read`, numba) on state arrays; ``read`` from Python
costs a few us, mostly the call, and the compiled trial loop
(:mod:`cosurg.task._trial_kernel`) calls the same function without leaving machine code.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosurg._exports import lazy_module
from cosurg.errors import ConfigError
from cosurg.validate import as_point_mm, as_points_mm

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ParticipantParams:
    """Parameters of one simulated participant (see the module docstring for sources).

    Attributes:
        name: label, e.g. "P1".
        skill: skill quantile in [0, 1] used to draw the parameters (0 = best).
        delay_s: visuomotor feedback delay [s].
        refractory_s: minimum time between correction onsets [s].
        dead_zone_mm: errors at or below this are not corrected [mm, task frame].
        speed_mm_s: preferred speed along the path [mm/s, task frame].
        lookahead_s: look-ahead time on the reference (distance = speed * time) [s].
        submovement_s: duration of a velocity-changing sub-movement [s].
        sdn_coef: SD of the planning noise divided by the planned magnitude [-].
        tremor_hz: centre frequency of the physiological tremor [Hz].
        tremor_rms_hand_mm: 3-D RMS tremor amplitude at the hand [mm].
        tremor_q: quality factor (centre frequency / bandwidth) of the tremor [-].
        motion_scale: hand-to-tool motion scale applied to the tremor [-].
    """

    name: str = "P"
    skill: float = 0.5
    delay_s: float = 0.2
    refractory_s: float = 0.2
    dead_zone_mm: float = 0.5
    speed_mm_s: float = 15.0
    lookahead_s: float = 0.45
    submovement_s: float = 0.3
    sdn_coef: float = 0.08
    tremor_hz: float = 10.0
    tremor_rms_hand_mm: float = 0.1
    tremor_q: float = 4.0
    motion_scale: float = 0.2

    def __post_init__(self) -> None:
        positive = (
            "delay_s", "refractory_s", "dead_zone_mm", "speed_mm_s", "lookahead_s",
            "submovement_s", "tremor_hz", "tremor_q", "motion_scale",
        )  # fmt: skip
        for field in positive:
            v = getattr(self, field)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"participant {self.name}: {field} must be > 0, got {v}")
        for field in ("sdn_coef", "tremor_rms_hand_mm"):
            v = getattr(self, field)
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"participant {self.name}: {field} must be >= 0, got {v}")
        if not 0.0 <= self.skill <= 1.0:
            raise ConfigError(f"participant {self.name}: skill must be in [0, 1], got {self.skill}")


# (field, best, worst) for skill-linked parameters; (field, lo, hi) for the others.
_SKILL_RANGES = (
    ("delay_s", 0.15, 0.25),
    ("refractory_s", 0.17, 0.25),
    ("dead_zone_mm", 0.3, 0.9),
    ("sdn_coef", 0.04, 0.12),
    ("tremor_rms_hand_mm", 0.05, 0.20),
)
_FREE_RANGES = (
    ("speed_mm_s", 12.0, 22.0),
    ("lookahead_s", 0.35, 0.6),
    ("submovement_s", 0.25, 0.35),
    ("tremor_hz", 8.0, 12.0),
)
_SKILL_JITTER = 0.1


def sample_participants(
    n: int = 5, seed: int = 0, *, motion_scale: float = 0.2, noise_scale: float = 1.0
) -> list[ParticipantParams]:
    """Draw ``n`` participants P1..Pn of decreasing skill from seeded distributions.

    Args:
        n: number of participants (>= 1).
        seed: seed of the generator; the default set is ``sample_participants()``.
        motion_scale: hand-to-tool scale applied to the tremor [-].
        noise_scale: factor on the drawn ``sdn_coef`` and ``tremor_rms_hand_mm`` (the
            operator's noise and tremor against the literature values), >= 0; the
            other parameters and the random draws do not change with it.

    Returns:
        n :class:`ParticipantParams`, P1 the most skilled (skill quantile 0.5/n).
    """
    if int(n) < 1:
        raise ConfigError(f"sample_participants: n must be >= 1, got {n}")
    if not (math.isfinite(noise_scale) and noise_scale >= 0.0):
        raise ConfigError(f"sample_participants: noise_scale must be >= 0, got {noise_scale}")
    rng = np.random.default_rng(seed)
    out = []
    for i in range(int(n)):
        q = (i + 0.5) / n
        values: dict[str, float] = {}
        for field, best, worst in _SKILL_RANGES:
            u = min(max(q + _SKILL_JITTER * float(rng.standard_normal()), 0.0), 1.0)
            values[field] = best + u * (worst - best)
        for field, lo, hi in _FREE_RANGES:
            values[field] = float(rng.uniform(lo, hi))
        if noise_scale != 1.0:
            values["sdn_coef"] *= noise_scale
            values["tremor_rms_hand_mm"] *= noise_scale
        out.append(
            ParticipantParams(name=f"P{i + 1}", skill=q, motion_scale=motion_scale, **values)
        )
    return out


def perceived_path(reference_mm: FloatArray, resolution_mm: float = 1.0) -> FloatArray:
    """The reference as the operator perceives it: decimated and lightly smoothed.

    A recorded demonstration is a dense polyline with sub-millimetre jitter and
    dwell clusters; an operator looking at it sees a smooth curve. Points closer
    than ``resolution_mm`` to the last kept one are dropped (the end point is
    always kept), then interior points get one pass of a [1, 2, 1] / 4 filter.
    The 1 mm resolution is chosen (about what a path drawn in a camera view of a
    100 mm workspace resolves); it only serves the operator's aiming, metrics
    still measure against the raw reference.

    Args:
        reference_mm: (M, 3) finite polyline [mm].
        resolution_mm: decimation distance [mm].

    Returns:
        (K, 3) polyline, K <= M, same first and last points.
    """
    pts = reference_mm.tolist()
    r2 = resolution_mm * resolution_mm
    kept = [pts[0]]
    kx, ky, kz = pts[0]
    for x, y, z in pts[1:-1]:
        if (x - kx) ** 2 + (y - ky) ** 2 + (z - kz) ** 2 >= r2:
            kept.append([x, y, z])
            kx, ky, kz = x, y, z
    ex, ey, ez = pts[-1]
    if len(kept) > 1 and (ex - kx) ** 2 + (ey - ky) ** 2 + (ez - kz) ** 2 < 0.25 * r2:
        kept.pop()  # the last kept point is too close to the end point
    kept.append(pts[-1])
    out = np.array(kept, dtype=np.float64)
    if len(out) > 2:
        out[1:-1] = 0.25 * out[:-2] + 0.5 * out[1:-1] + 0.25 * out[2:]
    seg_ok = np.linalg.norm(np.diff(out, axis=0), axis=1) > 1e-9
    return out[np.concatenate([[True], seg_ok])]


def tremor_ar2(
    f0_hz: float, q: float, rms_mm: float, period_s: float
) -> tuple[float, float, float]:
    """AR(2) resonator x_k = a1 x_{k-1} + a2 x_{k-2} + b e_k with e_k ~ N(0, 1).

    Poles at radius exp(-pi * (f0/q) * period) and angle 2 pi f0 period (a -3 dB
    bandwidth of f0/q); b is set so that the stationary SD of x is ``rms_mm``.

    Returns:
        (a1, a2, b).
    """
    r = math.exp(-math.pi * (f0_hz / q) * period_s)
    a1 = 2.0 * r * math.cos(2.0 * math.pi * f0_hz * period_s)
    a2 = -r * r
    gamma0 = (1.0 - a2) / ((1.0 + a2) * ((1.0 - a2) ** 2 - a1 * a1))  # var for b = 1
    return a1, a2, rms_mm / math.sqrt(gamma0)


def _quintic(
    d: float, v0: float, a0: float, v1: float, T: float
) -> tuple[float, float, float, float, float]:
    """Coefficients c1..c5 of x(s) = sum c_i s^i, s = t/T in [0, 1], minimum jerk.

    Boundary conditions x(0) = 0, x'(0) = v0, x''(0) = a0, x(T) = d, x'(T) = v1, x''(T) = 0.
    (The compiled kernel's, :func:`cosurg.operators._kernels._quintic`.)
    """
    out = np.zeros(5)
    kernels()._quintic(out, 0, float(d), float(v0), float(a0), float(v1), float(T))
    c1, c2, c3, c4, c5 = out.tolist()
    return c1, c2, c3, c4, c5


@functools.lru_cache(maxsize=16)
def _perceived_geometry(
    ref_bytes: bytes, shape: tuple[int, ...]
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """(perceived path (K, 3), segments (K-1, 3), their lengths, the kernel's ``pg``) of a
    reference given by its bytes (read-only arrays, computed once per reference)."""
    K = kernels()
    ref = perceived_path(np.frombuffer(ref_bytes, dtype=np.float64).reshape(shape))
    if len(ref) < 2:
        raise ConfigError("reference_mm needs at least 2 points 1 mm or more apart")
    seg = np.diff(ref, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    nseg = len(seg_len)
    pg = np.zeros((9, nseg + 1))
    pg[K.G_X : K.G_X + 3, :nseg] = ref[:-1].T
    pg[K.G_DX : K.G_DX + 3, :nseg] = seg.T
    pg[K.G_IL2, :nseg] = 1.0 / seg_len**2
    pg[K.G_IL, :nseg] = 1.0 / seg_len
    pg[K.G_CUM, 1:] = np.cumsum(seg_len)
    for a in (ref, seg, seg_len, pg):
        a.flags.writeable = False
    return ref, seg, seg_len, pg


@functools.lru_cache(maxsize=64)
def _start_segment(ref_bytes: bytes, shape: tuple[int, ...], start_bytes: bytes) -> int:
    """Index of the perceived path's segment closest to the start, where the local
    searches begin (computed once per reference and start)."""
    ref, seg, seg_len, _ = _perceived_geometry(ref_bytes, shape)
    start = np.frombuffer(start_bytes, dtype=np.float64)
    u = np.clip(np.einsum("ij,ij->i", start - ref[:-1], seg) / seg_len**2, 0.0, 1.0)
    d2 = np.sum((ref[:-1] + u[:, None] * seg - start) ** 2, axis=1)
    return int(np.argmin(d2))


kernels = lazy_module("cosurg.operators._kernels")


class SimulatedParticipant:
    """A simulated operator implementing :class:`cosurg.operators.base.InputDevice`.

    It keeps two plans with the same onsets: the *intended* one (its efference
    copy, used by the forward model and the event trigger) and the *executed*
    one, which differs by the signal-dependent noise and drives the hand. The
    participant learns about its execution error only by seeing the tool.

    The per-tick behaviour is compiled (:func:`cosurg.operators._kernels.read`) on
    state arrays that :meth:`reset` fills; :attr:`state` gives them to the compiled
    trial loop.

    Args:
        params: the participant's parameters.
        max_onsets: capacity of the onset log (``onsets_s``); later onsets are not logged.
    """

    def __init__(self, params: ParticipantParams, *, max_onsets: int = 4096) -> None:
        self.params = params
        self._onsets = np.zeros(int(max_onsets))
        self._si = np.zeros(6, dtype=np.int64)
        self._ready = False

    @property
    def onsets_s(self) -> FloatArray:
        """(K,) times of the correction (sub-movement) onsets of the current trial [s] (a copy)."""
        return self._onsets[: int(self._si[4])].copy()

    def reset(
        self,
        reference_mm: ArrayLike,
        start_mm: ArrayLike,
        target_mm: ArrayLike,
        period_s: float = 0.01,
        seed: int | None = None,
    ) -> FloatArray:
        """Start a trial; returns the initial hand position (= ``start_mm``) [mm].

        Args:
            reference_mm: (M, 3) visible reference path [mm], M >= 2.
            start_mm: (3,) start tool position [mm].
            target_mm: (3,) target [mm].
            period_s: control period [s].
            seed: seed of this trial's ``np.random.Generator``.
        """
        K = kernels()
        p = self.params
        ref = as_points_mm(reference_mm, "simulated participant reference_mm")
        start = as_point_mm(start_mm, "simulated participant start_mm")
        target = as_point_mm(target_mm, "simulated participant target_mm")
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ConfigError(f"period_s must be > 0, got {period_s}")
        key, ref_mm_shape = ref.tobytes(), ref.shape
        ref, seg, seg_len, pg = _perceived_geometry(key, ref_mm_shape)
        nseg = len(seg_len)
        self._pg = pg

        a1, a2, b = tremor_ar2(
            p.tremor_hz, p.tremor_q, p.tremor_rms_hand_mm * p.motion_scale / math.sqrt(3.0),
            period_s,
        )  # fmt: skip
        pp = np.zeros(K.P_SIZE)
        pp[K.P_REFRACTORY], pp[K.P_DEAD_ZONE], pp[K.P_SPEED] = (
            p.refractory_s, p.dead_zone_mm, p.speed_mm_s,
        )  # fmt: skip
        pp[K.P_LOOKAHEAD_S], pp[K.P_SUB], pp[K.P_SDN] = p.lookahead_s, p.submovement_s, p.sdn_coef
        pp[K.P_LOOKAHEAD_MM] = p.speed_mm_s * p.lookahead_s
        pp[K.P_S] = pg[K.G_CUM, nseg]
        pp[K.P_TARGET : K.P_TARGET + 3] = target
        pp[K.P_A1], pp[K.P_A2], pp[K.P_B] = a1, a2, b
        self._pp = pp

        n_delay = max(0, round(p.delay_s / period_s))
        si = self._si
        si[:] = 0
        si[K.I_J] = si[K.I_JA] = _start_segment(key, ref_mm_shape, start.tobytes())
        si[K.I_NBUF] = n_delay + 1
        self._rb = np.repeat(np.concatenate([start, start])[:, None], n_delay + 1, axis=1)

        # plans (intended, executed): (h0, D, ve, coefficients), a quintic on
        # [t_on, t_on + T] and then constant velocity ve; both start at rest
        st = np.zeros(K.S_SIZE)
        for o in (K.S_LAST, K.S_HI, K.S_PI, K.S_PE):
            st[o : o + 3] = start  # last valid tool, intended hand, plan origins
        st[K.S_T_ON], st[K.S_T], st[K.S_T_LAST] = 0.0, 1.0, -math.inf

        self._rng = rng = np.random.default_rng(seed)
        # start the tremor in its stationary distribution (no warm-up transient)
        g0 = (1.0 - a2) / ((1.0 + a2) * ((1.0 - a2) ** 2 - a1**2))
        rho = a1 / (1.0 - a2)
        z = rng.standard_normal((2, 3)) * b * math.sqrt(g0)
        st[K.S_W1 : K.S_W1 + 3] = z[0]
        st[K.S_W2 : K.S_W2 + 3] = rho * z[0] + math.sqrt(1.0 - rho * rho) * z[1]
        self._st = st
        self._noise = np.empty((0, K.NOISE_BLOCK))
        self._ready = True
        return start.copy()

    @property
    def state(self) -> tuple[np.ndarray, ...]:
        """The kernel's state arrays (pp, pg, st, si, rb, noise, onsets), after
        :meth:`ensure_noise`; the compiled trial loop advances them in place."""
        return self._pp, self._pg, self._st, self._si, self._rb, self._noise, self._onsets

    def ensure_noise(self, n_reads: int = 1) -> None:
        """Draw noise blocks (in order, from the trial's generator) for ``n_reads`` reads."""
        K = kernels()
        need = (int(self._si[K.I_C]) + 2 * n_reads - 1) // K.TRIPLES + 1
        if need > self._noise.shape[0]:
            more = self._rng.standard_normal((need - self._noise.shape[0], K.NOISE_BLOCK))
            self._noise = np.concatenate([self._noise, more]) if self._noise.size else more

    def read(self, t_s: float, tool_mm: ArrayLike) -> FloatArray:
        """Hand position [mm, task frame] for time ``t_s`` given the measured tool [mm].

        Call once per ``period_s``: the delay line counts calls. A non-finite
        ``tool_mm`` is treated as a dropped sample (the last valid one is kept).
        """
        if not self._ready:
            raise ConfigError("SimulatedParticipant.read() called before reset()")
        try:
            x, y, z = tool_mm.tolist()  # type: ignore[union-attr]
        except (AttributeError, TypeError, ValueError):
            arr = np.asarray(tool_mm, dtype=np.float64)
            if arr.shape != (3,):
                raise ConfigError(f"tool_mm must have shape (3,), got {arr.shape}") from None
            x, y, z = arr.tolist()
        K = kernels()
        if not K.noise_ok(self._si, self._noise):
            self.ensure_noise()
        return np.array(
            K.read(float(t_s), float(x), float(y), float(z), *self.state), dtype=np.float64
        )

    def close(self) -> None:
        """Nothing to release."""
        self._ready = False
