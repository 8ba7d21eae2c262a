"""Per-trial performance metrics of the user study (paper Sec. IV-C).

Everything is in the task frame: positions in mm, times in s. All functions are
pure and vectorised over samples.

- :func:`integrated_path_error`: the integral of the distance to the reference path,
  over time (mm·s) and over the executed arc length (mm²).
- :func:`completion_time`: time from the start to the first entry into the target sphere.
- :func:`ldlj`: log dimensionless jerk of the speed profile (Balasubramanian et al. 2015),
  the toolbox's standard formula, with an optional stated low-pass filter.
- :func:`sparc`: spectral arc length of the speed profile (Balasubramanian et al. 2015),
  following the authors' reference implementation (github.com/siva82kb/smoothness).
- :func:`prediction_error`, :func:`alpha_stats`: the LMS prediction error and the
  dominance-factor statistics of one trial.

A metric that is *undefined* for a trial (too few samples for it, no motion, a flat
spectrum) raises :class:`UndefinedMetricError`, a :class:`~cosurg.errors.DataError`;
any other ``DataError`` is a bad input. :func:`cosurg.study.outcome.trial_outcome`
stores the first kind as NULL and lets the second through.

Reference: S. Balasubramanian, A. Melendez-Calderon, A. Roby-Brami, E. Burdet,
"On the analysis of movement smoothness", J. NeuroEng. Rehabil. 12:112, 2015.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.signal import butter, sosfilt_zi

from cosurg.errors import ConfigError, DataError
from cosurg.validate import as_point_mm, as_points_mm

__all__ = [
    "AlphaStats",
    "PathError",
    "UndefinedMetricError",
    "alpha_stats",
    "completion_time",
    "distance_to_polyline",
    "integrated_path_error",
    "ldlj",
    "prediction_error",
    "sparc",
    "speed_profile",
]

FloatArray = NDArray[np.float64]


class PathError(NamedTuple):
    """Integrated distance to the reference path.

    Attributes:
        time_mm_s: ∫ d(p(t), ref) dt over the trial [mm·s] (the paper's metric).
        arc_mm2: ∫ d(p, ref) ds along the executed path, ds = |dp| [mm²].
    """

    time_mm_s: float
    arc_mm2: float


class AlphaStats(NamedTuple):
    """Dominance-factor statistics of one trial.

    Attributes:
        mean: time-averaged α [-].
        share_above_half: fraction of the trial time with α > 0.5 [-].
        n_switches: number of changes of the active fuzzy rule set.
    """

    mean: float
    share_above_half: float
    n_switches: int


class UndefinedMetricError(DataError):
    """The metric is undefined for this trial (too few samples, no motion, flat spectrum)."""


def _positions(name: str, value: ArrayLike, min_len: int = 1) -> FloatArray:
    return as_points_mm(value, name, min_points=min_len)


def _times(t: ArrayLike, n: int) -> FloatArray:
    a = np.asarray(t, dtype=np.float64)
    if a.shape != (n,):
        raise DataError(f"t: expected shape ({n},) to match the positions, got {a.shape}")
    from cosurg.study._metric_kernels import finite_increasing

    if not finite_increasing(a):
        raise DataError("t: expected finite, strictly increasing times [s]")
    return a


def _signal(name: str, value: ArrayLike, min_len: int) -> FloatArray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim != 1:
        raise DataError(f"{name}: expected shape (N,) with N >= {min_len}, got {a.shape}")
    if a.shape[0] < min_len:
        raise UndefinedMetricError(
            f"{name}: expected shape (N,) with N >= {min_len}, got {a.shape}"
        )
    if not np.all(np.isfinite(a)):
        raise DataError(f"{name}: contains NaN or inf")
    return a


def _positive(name: str, value: float) -> float:
    v = float(value)
    if not np.isfinite(v) or v <= 0.0:
        raise ConfigError(f"{name}: expected a finite value > 0, got {value!r}")
    return v


def distance_to_polyline(points: ArrayLike, polyline: ArrayLike) -> FloatArray:
    """Euclidean distance from each point to the nearest point of a polyline.

    Exact (segments, not vertices): compiled, skipping blocks of segments that cannot
    hold the minimum (:mod:`cosurg.study._metric_kernels`).

    Args:
        points: (N, 3) points [mm].
        polyline: (M, 3) vertices [mm], M >= 1; repeated vertices are allowed.

    Returns:
        (N,) distances [mm].
    """
    return _distances(_positions("points", points), _positions("reference", polyline))


def _distances(p: FloatArray, ref: FloatArray) -> FloatArray:
    """:func:`distance_to_polyline` of validated points (N, 3) and vertices (M, 3)."""
    from cosurg.study._metric_kernels import distance_to_polyline_into

    if ref.shape[0] == 1:
        ref = np.vstack([ref, ref])
    out = np.empty(p.shape[0])
    distance_to_polyline_into(p, ref, out)
    return out


def integrated_path_error(positions: ArrayLike, t: ArrayLike, reference: ArrayLike) -> PathError:
    """Integrated path error of one trial (paper Sec. IV-C, metric 1).

    d(p, ref) is the distance to the nearest point on the reference polyline's segments.
    Both integrals use the trapezoid rule over the samples.

    Args:
        positions: (N, 3) tool positions [mm], N >= 2.
        t: (N,) strictly increasing sample times [s].
        reference: (M, 3) reference path vertices [mm].

    Returns:
        ``PathError(time_mm_s, arc_mm2)``: ∫ d dt [mm·s] and ∫ d ds [mm²].
    """
    p = _positions("positions", positions, min_len=2)
    return _path_error(p, _times(t, p.shape[0]), _positions("reference", reference))


def _path_error(p: FloatArray, t: FloatArray, ref: FloatArray) -> PathError:
    """:func:`integrated_path_error` of validated inputs."""
    from cosurg.study._metric_kernels import path_integrals

    time_int, arc_int = path_integrals(p, t, _distances(p, ref))
    return PathError(float(time_int), float(arc_int))


def completion_time(positions: ArrayLike, t: ArrayLike, target: ArrayLike, radius: float) -> float:
    """Time from the start to the first entry into the target sphere (Sec. IV-C, metric 2).

    The trajectory is taken as piecewise linear between samples, and the entry time is
    where that path first reaches ``|p - target| <= radius``: the crossing is solved
    exactly on the segment (a quadratic), so the result does not snap to the sample grid
    and a segment that cuts through the sphere between two outside samples counts.

    Args:
        positions: (N, 3) tool positions [mm].
        t: (N,) strictly increasing sample times [s].
        target: (3,) target centre [mm].
        radius: target radius [mm], > 0.

    Returns:
        Seconds since ``t[0]``; 0.0 if the first sample is inside; ``nan`` if the target
        is never reached (keeps metric arrays numeric; :mod:`cosurg.study.stats` drops
        and counts NaNs).
    """
    p = _positions("positions", positions)
    tt = _times(t, p.shape[0])
    return _completion_time(p, tt, as_point_mm(target, "target"), _positive("radius", radius))


def _completion_time(p: FloatArray, t: FloatArray, target: FloatArray, radius: float) -> float:
    """:func:`completion_time` of validated inputs."""
    from cosurg.study._metric_kernels import first_entry

    return float(first_entry(p, t, target, radius))


def speed_profile(positions: ArrayLike, t: ArrayLike) -> FloatArray:
    """Tangential speed |dp/dt| by second-order central differences (one-sided at the ends).

    Args:
        positions: (N, 3) positions [mm], N >= 3.
        t: (N,) strictly increasing sample times [s] (non-uniform spacing is allowed).

    Returns:
        (N,) speed [mm/s].
    """
    p = _positions("positions", positions, min_len=3)
    return _speed(p, _times(t, p.shape[0]))


def _speed(p: FloatArray, t: FloatArray) -> FloatArray:
    """:func:`speed_profile` of validated inputs (N >= 3)."""
    from cosurg.study._metric_kernels import gradient_speed

    out = np.empty(p.shape[0])
    gradient_speed(p, t, out)
    return out


def ldlj(speed: ArrayLike, dt: float, *, lowpass_hz: float | None = None, order: int = 4) -> float:
    """Log dimensionless jerk of a speed profile (Balasubramanian et al. 2015).

    The standard formula of the authors' smoothness toolbox (``log_dimensionless_jerk``,
    github.com/siva82kb/smoothness), which it matches to rounding error: for its example
    v = exp(-5 t²), t in [-1, 1) at 100 Hz, it gives -5.81636.

    LDLJ = -ln((T^3 / v_peak^2) · Σ (d²v/dt²)² dt), where

    * T = N · dt, the number of samples times the period (the toolbox's convention,
      not the span (N - 1) · dt between the first and last sample);
    * v_peak = max |v|;
    * d²v/dt² is the plain second difference (v[i+1] - 2 v[i] + v[i-1]) / dt² at the
      N - 2 interior samples, summed (rectangle rule) times dt.

    It is negative; closer to 0 is smoother. A minimum-jerk reach tends to
    -ln(720 / 1.875²) ≈ -5.322 as dt -> 0, whatever its duration and amplitude.

    Optional low-pass (``lowpass_hz``, off by default): a zero-phase Butterworth of
    ``order`` run forwards and backwards (``sosfiltfilt``: magnitude squared, -6 dB at
    the cut-off) before the formula, the signal padded by even reflection over
    min(N-1, 3 fs/lowpass_hz) samples (a rest-to-rest profile stays C² across the
    pad; odd reflection would flip v'' and bias LDLJ upwards). 5 Hz keeps voluntary
    motion and attenuates physiological tremor (8-12 Hz) by >= 40× (gain 0.023 at
    8 Hz). The study passes its cut-off explicitly (``StudyConfig.ldlj_lowpass_hz``).

    Args:
        speed: (N,) uniformly sampled speed profile [mm/s], N >= 4, not all zero.
        dt: sample period [s].
        lowpass_hz: Butterworth cut-off [Hz], < fs/2, or None (default) for none.
        order: Butterworth order (applied forwards and backwards).

    Returns:
        LDLJ [-].
    """
    v = _signal("speed", speed, min_len=4)
    h = _positive("dt", dt)
    if lowpass_hz is not None:
        fc = _positive("lowpass_hz", lowpass_hz)
        fs = 1.0 / h
        if fc >= 0.5 * fs:
            raise ConfigError(f"lowpass_hz: expected < fs/2 = {0.5 * fs:g} Hz, got {fc:g}")
        if order < 1:
            raise ConfigError(f"order: expected >= 1, got {order}")
        padlen = min(v.shape[0] - 1, int(np.ceil(3.0 * fs / fc)))
        v = _filtfilt_even(order, fc, fs, v, padlen)
    v_peak = float(np.max(np.abs(v)))
    if v_peak == 0.0:
        raise UndefinedMetricError(
            "speed: all zero, LDLJ is undefined for a movement with no motion"
        )
    d2v = (v[2:] - 2.0 * v[1:-1] + v[:-2]) / (h * h)
    duration = v.shape[0] * h
    jerk_int = float(np.sum(d2v * d2v)) * h
    if jerk_int == 0.0:
        raise UndefinedMetricError("speed: constant profile, LDLJ is undefined (zero jerk)")
    return float(-np.log(duration**3 / v_peak**2 * jerk_int))


@functools.lru_cache(maxsize=16)
def _butter_sos(order: int, fc: float, fs: float) -> tuple[FloatArray, FloatArray]:
    """(sos, sosfilt_zi(sos)) of a low-pass Butterworth, designed once per setting
    (read-only)."""
    sos: FloatArray = butter(order, fc, fs=fs, output="sos")
    zi: FloatArray = sosfilt_zi(sos)
    for a in (sos, zi):
        a.flags.writeable = False
    return sos, zi


def _filtfilt_even(order: int, fc: float, fs: float, v: FloatArray, padlen: int) -> FloatArray:
    """``sosfiltfilt(sos, v, padtype="even", padlen=padlen)``, step for step, with the
    filter and its initial state designed once (:func:`_butter_sos`) and the biquads
    compiled (:func:`cosurg.study._metric_kernels.sosfilt`)."""
    from cosurg.study._metric_kernels import sosfilt

    sos, zi = _butter_sos(order, fc, fs)
    ext = np.concatenate((v[padlen:0:-1], v, v[-2 : -(padlen + 2) : -1])) if padlen > 0 else v
    y = np.empty(ext.shape[0])
    sosfilt(sos, np.ascontiguousarray(ext), zi * ext[0], y)
    back = np.empty(ext.shape[0])
    sosfilt(sos, y[::-1].copy(), zi * y[-1], back)
    y = back[::-1]
    return y[padlen:-padlen] if padlen > 0 else y


def sparc(
    speed: ArrayLike,
    fs: float,
    *,
    fc_hz: float = 10.0,
    amp_threshold: float = 0.05,
    pad_level: int = 4,
) -> float:
    """Spectral arc length (SPARC) of a speed profile (Balasubramanian et al. 2015).

    As in the authors' reference code: zero-pad to 2^(ceil(log2 N) + pad_level) samples,
    take |FFT| normalised by its maximum, keep frequencies <= fc_hz, then keep the bins
    from the first to the last with magnitude >= amp_threshold, and return minus the arc
    length of that curve with frequency normalised by its selected range. Negative;
    closer to 0 is smoother. No extra filter: ``fc_hz`` is the low-pass. Only
    frequencies up to fs/2 are used (the reference would wrap for fc_hz > fs/2).

    Args:
        speed: (N,) uniformly sampled speed profile [mm/s], N >= 2, not all zero.
        fs: sampling frequency [Hz].
        fc_hz: upper cut-off of the spectrum [Hz].
        amp_threshold: adaptive cut-off threshold on the normalised magnitude [-].
        pad_level: extra powers of two of zero padding.

    Returns:
        SPARC [-].
    """
    v = _signal("speed", speed, min_len=2)
    rate = _positive("fs", fs)
    fc = _positive("fc_hz", fc_hz)
    th = _positive("amp_threshold", amp_threshold)
    if pad_level < 0:
        raise ConfigError(f"pad_level: expected >= 0, got {pad_level}")
    from cosurg.study._metric_kernels import spectral_arc

    nfft = 2 ** (int(np.ceil(np.log2(v.shape[0]))) + pad_level)
    value = float(spectral_arc(np.fft.rfft(v, nfft), rate / nfft, fc, th))
    if math.isnan(value):
        raise UndefinedMetricError(
            "speed: all zero, SPARC is undefined for a movement with no motion"
        )
    if value == -math.inf:
        raise UndefinedMetricError(
            f"speed: fewer than 2 spectral bins below fc_hz={fc:g} Hz reach "
            f"amp_threshold={th:g}; SPARC is undefined (raise pad_level or fc_hz)"
        )
    return value


def prediction_error(predicted: ArrayLike, positions: ArrayLike) -> float:
    """Mean Euclidean error of k-step position predictions in one trial [mm].

    ``predicted[i, j]`` is the position predicted at sample i for sample i + j + 1
    (j = 0..K-1). Pairs whose target lies past the end of the record, and NaN
    predictions (e.g. before the filter has its history), are left out.

    Args:
        predicted: (N, K, 3) predicted positions [mm].
        positions: (N, 3) realised positions [mm].

    Returns:
        Mean error over all valid (i, j) pairs [mm]; ``nan`` if there are none.
    """
    real = _positions("positions", positions)
    pred = np.asarray(predicted, dtype=np.float64)
    n = real.shape[0]
    if pred.ndim != 3 or pred.shape[0] != n or pred.shape[2] != 3:
        raise DataError(f"predicted: expected shape ({n}, K, 3), got {pred.shape}")
    from cosurg.study._metric_kernels import prediction_error_sum

    total, count = prediction_error_sum(np.ascontiguousarray(pred), np.ascontiguousarray(real))
    return total / count if count else float("nan")


def alpha_stats(alpha: ArrayLike, rule_index: ArrayLike, t: ArrayLike) -> AlphaStats:
    """Statistics of the dominance factor α and of the fuzzy rule-set switching.

    Each sample holds until the next one (zero-order hold, as the controller applies α
    for one tick), so the last sample carries no time weight.

    Args:
        alpha: (N,) dominance factor in [0, 1], N >= 2.
        rule_index: (N,) integer index of the active rule set.
        t: (N,) strictly increasing sample times [s].

    Returns:
        ``AlphaStats(mean, share_above_half, n_switches)``; "above" is strict, α > 0.5.
    """
    a = _signal("alpha", alpha, min_len=2)
    rules = np.asarray(rule_index)
    if rules.shape != a.shape or not np.issubdtype(rules.dtype, np.integer):
        raise DataError(
            f"rule_index: expected integers of shape {a.shape}, got {rules.dtype} {rules.shape}"
        )
    from cosurg.study._metric_kernels import hold_stats

    mean, above, switches = hold_stats(
        a, np.ascontiguousarray(rules, dtype=np.int64), _times(t, a.shape[0])
    )
    return AlphaStats(mean=float(mean), share_above_half=float(above), n_switches=int(switches))
