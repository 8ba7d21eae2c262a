"""Tests for cosurg.study.metrics against closed forms and independent computations."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from cosurg.errors import ConfigError, DataError
from cosurg.study.metrics import (
    alpha_stats,
    completion_time,
    distance_to_polyline,
    integrated_path_error,
    ldlj,
    prediction_error,
    sparc,
    speed_profile,
)

# Minimum jerk: v(τ) = 30 τ²(1-τ)² D/T, v_peak = 1.875 D/T,
# d²v/dt² = 30 (2 - 12τ + 12τ²) D/T³, ∫_0^1 (2 - 12τ + 12τ²)² dτ = 4 - 24 + 64 - 72 + 28.8 = 0.8
# -> ∫ (d²v/dt²)² dt = 900 · 0.8 D²/T⁵ = 720 D²/T⁵ -> LDLJ = -ln(720 / 1.875²).
LDLJ_MIN_JERK = -math.log(720.0 / 1.875**2)


def min_jerk_speed(duration_s: float, distance_mm: float, fs: float) -> np.ndarray:
    t = np.linspace(0.0, duration_s, round(duration_s * fs) + 1)
    tau = t / duration_s
    return 30.0 * tau**2 * (1.0 - tau) ** 2 * distance_mm / duration_s


# ---------------------------------------------------------------- LDLJ


def test_min_jerk_constant_value():
    assert LDLJ_MIN_JERK == pytest.approx(-5.322033893, abs=1e-9)


@pytest.mark.parametrize(("duration_s", "distance_mm"), [(0.8, 10.0), (1.5, 40.0), (6.0, 120.0)])
def test_ldlj_min_jerk_raw(duration_s, distance_mm):
    # The standard formula (T = N dt, rectangle sum over interior samples) is O(dt/T)
    # off the continuous value: within 1e-3 at 10 kHz for T >= 0.8 s.
    fs = 10000.0
    v = min_jerk_speed(duration_s, distance_mm, fs)
    assert ldlj(v, 1.0 / fs) == pytest.approx(LDLJ_MIN_JERK, abs=1e-3)


def test_ldlj_matches_toolbox_gaussian_example():
    # Balasubramanian et al.'s smoothness toolbox: log_dimensionless_jerk of
    # exp(-5 t^2), t = arange(-1, 1, 0.01) (fs = 100 Hz) is -5.81636.
    t = np.arange(-1.0, 1.0, 0.01)
    assert ldlj(np.exp(-5.0 * t**2), 0.01) == pytest.approx(-5.81636, abs=1e-4)
    # The old variant (a 5 Hz low-pass by default) gave -5.8108: the default is unfiltered.
    assert ldlj(np.exp(-5.0 * t**2), 0.01, lowpass_hz=5.0) != pytest.approx(-5.81636, abs=1e-3)


def test_ldlj_5hz_filter_keeps_value():
    # The study's 5 Hz zero-phase filter must not change a >= 3 s voluntary reach.
    fs = 1000.0
    v = min_jerk_speed(3.0, 50.0, fs)
    assert ldlj(v, 1.0 / fs, lowpass_hz=5.0) == pytest.approx(LDLJ_MIN_JERK, abs=1e-3)


def test_ldlj_sine_squared_closed_form():
    # v = V sin²(πt/T): v'' = V (2π²/T²) cos(2πt/T), ∫_0^T (v'')² dt = 2π⁴ V²/T³,
    # so LDLJ = -ln(T³/V² · 2π⁴ V²/T³) = -ln(2π⁴) for any V, T.
    # The sampled formula uses T = N dt = duration + dt: the continuous value with that
    # T is expected - 3 ln((duration + dt) / duration); the rest is O(dt²).
    duration_s, fs = 2.5, 20000.0
    t = np.linspace(0.0, duration_s, round(duration_s * fs) + 1)
    v = 7.0 * np.sin(np.pi * t / duration_s) ** 2
    expected = -math.log(2.0 * math.pi**4) - 3.0 * math.log1p(1.0 / (fs * duration_s))
    assert ldlj(v, 1.0 / fs) == pytest.approx(expected, abs=1e-4)


def test_ldlj_truncated_gaussian_against_quad():
    sigma, half = 0.3, 1.0
    fs = 20000.0
    t = np.linspace(-half, half, round(2 * half * fs) + 1)
    v = np.exp(-(t**2) / (2 * sigma**2))

    def d2v(x: float) -> float:
        return (x**2 / sigma**4 - 1.0 / sigma**2) * math.exp(-(x**2) / (2 * sigma**2))

    jerk_int, _ = quad(lambda x: d2v(x) ** 2, -half, half, epsabs=1e-12)
    n_dt = (t.shape[0]) / fs  # T = N dt, the toolbox's convention
    expected = -math.log(n_dt**3 / 1.0**2 * jerk_int)
    assert ldlj(v, 1.0 / fs) == pytest.approx(expected, abs=1e-4)


@settings(max_examples=25, deadline=None)
@given(
    scale=st.floats(0.01, 100.0),
    duration_s=st.floats(1.0, 5.0),
)
def test_ldlj_dimensionless(scale, duration_s):
    fs = 500.0
    v = min_jerk_speed(duration_s, 30.0, fs)
    assert ldlj(scale * v, 1.0 / fs, lowpass_hz=None) == pytest.approx(
        ldlj(v, 1.0 / fs, lowpass_hz=None), abs=1e-9
    )
    assert ldlj(v, 1.0 / fs, lowpass_hz=None) == pytest.approx(LDLJ_MIN_JERK, abs=5e-3)


def test_ldlj_tremor_lowers_and_filter_recovers():
    fs, duration_s, distance_mm = 500.0, 4.0, 60.0
    t = np.arange(round(duration_s * fs) + 1) / fs
    tau = t / duration_s
    x = distance_mm * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)  # minimum-jerk position
    reach = np.stack([x, 0 * t, 0 * t], axis=1)
    # 20 µm of 10 Hz tremor in each axis, different phases.
    phase = np.array([0.0, 2.0, 4.0])
    tremor = 0.02 * np.sin(2 * np.pi * 10.0 * t[:, None] + phase[None, :])
    clean = ldlj(speed_profile(reach, t), 1 / fs, lowpass_hz=None)
    raw = ldlj(speed_profile(reach + tremor, t), 1 / fs, lowpass_hz=None)
    filtered = ldlj(speed_profile(reach + tremor, t), 1 / fs, lowpass_hz=5.0)
    # Looser than the analytic-speed tests: the one-sided speed difference at t = 0 is
    # O(h²) off zero, and the end-point second difference amplifies it by 1/h².
    assert clean == pytest.approx(LDLJ_MIN_JERK, abs=1e-2)
    assert raw < clean - 3.0
    assert abs(filtered - clean) < 0.2 * abs(raw - clean)


def test_ldlj_bad_input():
    with pytest.raises(ConfigError, match="lowpass_hz"):
        ldlj(np.ones(100), 0.01, lowpass_hz=60.0)
    with pytest.raises(DataError, match="speed"):
        ldlj(np.zeros(100), 0.01)
    with pytest.raises(DataError, match="speed"):
        ldlj(np.ones(3), 0.01)
    with pytest.raises(ConfigError, match="dt"):
        ldlj(np.ones(10), 0.0)


def test_speed_profile_exact_for_quadratic_motion():
    t = np.sort(np.random.default_rng(0).uniform(0, 2, 50))
    p = np.stack([3 * t, -4 * t, 0.5 * t**2], axis=1)  # speed sqrt(25 + t²), exact at order 2
    assert np.allclose(speed_profile(p, t), np.sqrt(25 + t**2), rtol=1e-10, atol=1e-10)


# ---------------------------------------------------------------- SPARC


def sparc_direct(v: np.ndarray, fs: float, fc=10.0, th=0.05, pad=4) -> float:
    """Same definition, evaluated as a DTFT sum at the padded-FFT bin frequencies."""
    nfft = 2 ** (math.ceil(math.log2(v.size)) + pad)
    f = np.arange(nfft) * fs / nfft
    f = f[f <= fc]
    n = np.arange(v.size)
    mag = np.abs(np.exp(-2j * np.pi * np.outer(f, n) / fs) @ v)
    assert np.all(v >= 0)  # then |V(f)| <= Σ v = V(0): the maximum is the DC bin
    mag = mag / np.sum(v)
    idx = np.flatnonzero(mag >= th)
    f, mag = f[idx[0] : idx[-1] + 1], mag[idx[0] : idx[-1] + 1]
    length = 0.0
    for i in range(f.size - 1):
        length += math.hypot((f[i + 1] - f[i]) / (f[-1] - f[0]), mag[i + 1] - mag[i])
    return -length


def test_sparc_reference_docstring_value():
    # Example from the authors' reference implementation (siva82kb/smoothness):
    # t = arange(-1, 1, 0.01); move = exp(-5 t²); sparc(move, fs=100) -> -1.41403.
    t = np.arange(-1, 1, 0.01)
    assert sparc(np.exp(-5 * t**2), 100.0) == pytest.approx(-1.41403, abs=5e-6)


@pytest.mark.parametrize("fs", [60.0, 100.0, 250.0])
def test_sparc_against_direct_dft(fs):
    v = min_jerk_speed(1.3, 40.0, fs)
    assert sparc(v, fs) == pytest.approx(sparc_direct(v, fs), abs=1e-9)
    t = np.arange(-1.2, 1.2, 1 / fs)
    g = np.exp(-(t**2) / 0.1) + 0.4 * np.exp(-((t - 0.6) ** 2) / 0.05)
    assert sparc(g, fs) == pytest.approx(sparc_direct(g, fs), abs=1e-9)


def test_sparc_orders_smoothness():
    fs = 200.0
    t = np.arange(0, 3, 1 / fs)
    one = np.exp(-((t - 1.5) ** 2) / (2 * 0.3**2))
    # Two submovements with a dip between them: less smooth.
    two = np.exp(-((t - 1.0) ** 2) / (2 * 0.2**2)) + np.exp(-((t - 2.0) ** 2) / (2 * 0.2**2))
    tremor = one + 0.15 * np.sin(2 * np.pi * 6.0 * t)
    s_one, s_two, s_tremor = sparc(one, fs), sparc(two, fs), sparc(tremor, fs)
    assert s_one < 0
    assert s_two < s_one
    assert s_tremor < s_one


def test_sparc_bad_input():
    with pytest.raises(DataError, match="speed"):
        sparc(np.zeros(50), 100.0)
    with pytest.raises(ConfigError, match="fs"):
        sparc(np.ones(50), -1.0)


# ---------------------------------------------------------------- distance and path error


def test_distance_to_polyline_hand_values():
    ref = np.array([[0, 0, 0], [10, 0, 0], [10, 0, 0], [10, 10, 0]], dtype=float)
    pts = np.array(
        [[5, 3, 0], [12, 5, 0], [11, -1, 0], [-3, 4, 0], [10, 12, 0], [4, 0, -2]], dtype=float
    )
    expected = [3.0, 2.0, math.sqrt(2.0), 5.0, 2.0, 2.0]
    assert np.allclose(distance_to_polyline(pts, ref), expected, atol=1e-12)
    assert distance_to_polyline(pts[:1], ref[:1])[0] == pytest.approx(math.sqrt(34.0))


def test_distance_to_polyline_block_pruning_matches_brute_force():
    rng = np.random.default_rng(1)
    ref = np.cumsum(rng.normal(size=(200, 3)), axis=0)  # 13 blocks of 16 segments
    pts = rng.normal(scale=5.0, size=(300, 3))
    expected = np.empty(len(pts))
    for i, p in enumerate(pts):  # brute force, point by point and segment by segment
        best = np.inf
        for a, b in zip(ref[:-1], ref[1:], strict=True):
            u = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0, 1)
            best = min(best, float(np.linalg.norm(p - (a + u * (b - a)))))
        expected[i] = best
    assert np.allclose(distance_to_polyline(pts, ref), expected, atol=1e-12)


def test_integrated_path_error_constant_offset():
    # Reference: x axis from 0 to 100 mm. Path: parallel at distance r, non-uniform times.
    r = 2.5
    x = np.linspace(0.0, 100.0, 401)
    t = 1.0 + np.cumsum(np.r_[0.0, np.random.default_rng(2).uniform(0.005, 0.03, 400)])
    path = np.stack([x, np.full_like(x, r * 0.6), np.full_like(x, r * 0.8)], axis=1)
    ref = np.array([[0, 0, 0], [40, 0, 0], [100, 0, 0]], dtype=float)
    err = integrated_path_error(path, t, ref)
    assert err.time_mm_s == pytest.approx(r * (t[-1] - t[0]), rel=1e-12)
    assert err.arc_mm2 == pytest.approx(r * 100.0, rel=1e-12)


def test_integrated_path_error_linear_distance_trapezoid_exact():
    # d(t) = t (moving straight away from a point reference): ∫_0^2 t dt = 2, ds = dt.
    t = np.linspace(0, 2, 7)
    path = np.stack([t, 0 * t, 0 * t], axis=1)
    err = integrated_path_error(path, t, np.zeros((1, 3)))
    assert err.time_mm_s == pytest.approx(2.0, rel=1e-12)
    assert err.arc_mm2 == pytest.approx(2.0, rel=1e-12)


def test_integrated_path_error_bad_input():
    with pytest.raises(DataError, match="t"):
        integrated_path_error(np.zeros((3, 3)), [0, 1, 1], np.zeros((2, 3)))
    with pytest.raises(DataError, match="positions"):
        integrated_path_error(np.zeros((3, 2)), [0, 1, 2], np.zeros((2, 3)))


# ---------------------------------------------------------------- completion time


def test_completion_time_linear_entry():
    # 10 mm/s along x from x = 0 at t = 2 s; target at x = 50, radius 5: enters at x = 45.
    t = 2.0 + np.arange(0, 8, 0.3)
    p = np.stack([10.0 * (t - 2.0), 0 * t, 0 * t], axis=1)
    assert completion_time(p, t, [50.0, 0.0, 0.0], 5.0) == pytest.approx(4.5, abs=1e-12)


def test_completion_time_chord_through_sphere():
    # Both samples outside the unit sphere; the segment y = 0.9 enters at x = -sqrt(0.19).
    p = np.array([[-1.0, 0.9, 0.0], [1.0, 0.9, 0.0], [3.0, 0.9, 0.0]])
    t = np.array([0.0, 1.0, 2.0])
    expected = (1.0 - math.sqrt(0.19)) / 2.0
    assert completion_time(p, t, [0, 0, 0], 1.0) == pytest.approx(expected, abs=1e-12)


def test_completion_time_never_and_start_inside():
    p = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]])
    t = np.array([0.0, 1.0, 2.0])
    assert math.isnan(completion_time(p, t, [10.0, 0, 0], 1.0))
    assert completion_time(p, t, [0.5, 0, 0], 1.0) == 0.0
    with pytest.raises(ConfigError, match="radius"):
        completion_time(p, t, [0, 0, 0], 0.0)


# ---------------------------------------------------------------- LMS error and alpha


def test_prediction_error_hand_values():
    positions = np.stack([np.arange(5.0), np.zeros(5), np.zeros(5)], axis=1)
    pred = np.full((5, 2, 3), np.nan)
    pred[0, 0] = positions[1] + [0, 1, 0]  # error 1
    pred[0, 1] = positions[2] + [0, 0, 2]  # error 2
    pred[1, 0] = positions[2] + [3, 4, 0]  # error 5
    pred[3, 1] = positions[0]  # targets sample 5: past the end, ignored
    pred[4, 0] = positions[0]  # targets sample 5: ignored
    assert prediction_error(pred, positions) == pytest.approx((1 + 2 + 5) / 3)
    assert math.isnan(prediction_error(np.full((5, 1, 3), np.nan), positions))
    with pytest.raises(DataError, match="predicted"):
        prediction_error(np.zeros((4, 1, 3)), positions)


def test_alpha_stats_hand_values():
    alpha = np.array([0.2, 0.6, 0.5, 0.9, 0.1])
    rules = np.array([0, 0, 1, 1, 0])
    t = np.array([0.0, 1.0, 1.5, 3.5, 4.0])  # holds: 1.0, 0.5, 2.0, 0.5 s
    s = alpha_stats(alpha, rules, t)
    assert s.mean == pytest.approx((0.2 * 1.0 + 0.6 * 0.5 + 0.5 * 2.0 + 0.9 * 0.5) / 4.0)
    assert s.share_above_half == pytest.approx((0.5 + 0.5) / 4.0)
    assert s.n_switches == 2
    with pytest.raises(DataError, match="rule_index"):
        alpha_stats(alpha, rules.astype(float), t)


def _record(measured: np.ndarray) -> Any:
    """The fields of a TrialRecord that trial_outcome reads (a stand-in, no simulation)."""
    n = measured.shape[0]
    return SimpleNamespace(
        t=np.arange(n) * 0.01, measured=measured, success=False,
        disturbance_vector_mm=np.zeros(3), hand=measured.copy(),
        predicted_hand=np.full((n, 2, 3), np.nan), alpha=np.zeros(n),
        rule=np.zeros(n, np.int8),
    )  # fmt: skip


def test_trial_outcome_nulls_only_undefined_metrics() -> None:
    from cosurg.study.metrics import UndefinedMetricError
    from cosurg.study.outcome import trial_outcome

    task = SimpleNamespace(period_s=0.01, target_radius_mm=1.0, motion_scale=0.2)
    ref = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    # The tool never moves: LDLJ and SPARC are undefined (NaN); the rest is computed.
    still = trial_outcome(_record(np.zeros((50, 3))), ref, task)
    assert math.isnan(still["ldlj"]) and math.isnan(still["sparc"])
    assert still["path_error_mm_s"] == 0.0 and still["alpha_mean"] == 0.0
    assert math.isnan(still["completion_time_s"]) and math.isnan(still["prediction_error_mm"])
    # One tick: too short for a speed profile or the alpha statistics.
    short = trial_outcome(_record(np.zeros((1, 3))), ref, task)
    assert math.isnan(short["ldlj"]) and short["rule_switches"] is None
    # A malformed record is an error, not a NULL.
    bad = np.zeros((50, 3))
    bad[7, 1] = np.nan
    with pytest.raises(DataError, match="row 7") as err:
        trial_outcome(_record(bad), ref, task)
    assert not isinstance(err.value, UndefinedMetricError)
    with pytest.raises(UndefinedMetricError):
        ldlj(np.zeros(20), 0.01)


def test_trial_outcome_prediction_error_in_hand_frame_and_study_lowpass() -> None:
    """The hand-frame error is the task-frame one before motion scaling (÷ scale), and
    the LDLJ uses the low-pass that is passed (the study's named setting) or none."""
    from cosurg.study.outcome import trial_outcome

    n = 300
    t = np.arange(n) * 0.01
    tau = (t + 0.01) / (n * 0.01)
    x = 20.0 * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
    measured = np.stack([x, 0.05 * np.sin(2 * np.pi * 10.0 * t), 0 * t], axis=1)
    hand = measured.copy()
    pred = np.zeros((n, 2, 3))
    pred[:, :, :] = hand[:, None, :]
    pred[:, :, 1] += 0.1  # every prediction 0.1 mm off in y (plus the motion ahead)
    rec = SimpleNamespace(
        t=t, measured=measured, success=False, disturbance_vector_mm=np.zeros(3), hand=hand,
        predicted_hand=pred, alpha=np.zeros(n), rule=np.zeros(n, np.int8),
    )  # fmt: skip
    ref = np.array([[0.0, 0.0, 0.0], [20.0, 0.0, 0.0]])
    task = SimpleNamespace(period_s=0.01, target_radius_mm=1.0, motion_scale=0.25)
    raw = trial_outcome(rec, ref, task)
    filt = trial_outcome(rec, ref, task, ldlj_lowpass_hz=5.0)
    expected_task = prediction_error(pred, hand)
    assert raw["prediction_error_mm"] == pytest.approx(expected_task, rel=1e-12)
    assert raw["prediction_error_hand_mm"] == pytest.approx(expected_task / 0.25, rel=1e-12)
    p = np.vstack([ref[:1], measured])
    speed = speed_profile(p, np.concatenate([[0.0], t + 0.01]))
    assert raw["ldlj"] == pytest.approx(ldlj(speed, 0.01), abs=1e-12)
    assert filt["ldlj"] == pytest.approx(ldlj(speed, 0.01, lowpass_hz=5.0), abs=1e-12)
    assert filt["ldlj"] > raw["ldlj"] + 0.5  # the 10 Hz wobble is what the filter removes
