"""The metrics' compiled and cached parts against the library calls and formulas they replace."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import butter, sosfiltfilt

from cosurg.study.metrics import (
    _filtfilt_even,
    completion_time,
    distance_to_polyline,
    integrated_path_error,
    prediction_error,
    speed_profile,
)


@pytest.mark.parametrize("n", [4, 5, 31, 544, 3000])
def test_ldlj_lowpass_is_sosfiltfilt_bit_for_bit(n):
    v = np.abs(np.random.default_rng(n).standard_normal(n)).cumsum()
    padlen = min(n - 1, 60)
    expected = sosfiltfilt(butter(4, 5.0, fs=100.0, output="sos"), v, padtype="even", padlen=padlen)
    assert np.array_equal(_filtfilt_even(4, 5.0, 100.0, v, padlen), expected)


def test_prediction_error_is_the_mean_over_valid_pairs():
    rng = np.random.default_rng(3)
    real = rng.normal(size=(40, 3))
    pred = rng.normal(size=(40, 5, 3))
    pred[7, 2] = np.nan
    errs = [
        float(np.linalg.norm(pred[i, j] - real[i + j + 1]))
        for i in range(40)
        for j in range(5)
        if i + j + 1 < 40 and not (i == 7 and j == 2)
    ]
    assert prediction_error(pred, real) == pytest.approx(np.mean(errs), rel=1e-14)
    assert np.isnan(prediction_error(np.full((3, 2, 3), np.nan), real[:3]))


def _walk(seed: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A random tool path (n, 3) [mm] and strictly increasing, non-uniform times [s]."""
    rng = np.random.default_rng(seed)
    p = rng.normal(scale=0.3, size=(n, 3)).cumsum(axis=0)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.005, 0.015, size=n - 1))])
    return p, t


@pytest.mark.parametrize("n", [3, 4, 50, 700])
def test_speed_profile_is_numpy_gradient(n):
    p, t = _walk(n, n)
    want = np.linalg.norm(np.gradient(p, t, axis=0, edge_order=2), axis=1)
    np.testing.assert_allclose(speed_profile(p, t), want, rtol=1e-12, atol=1e-12)
    u = np.arange(n) * 0.01  # uniform spacing: numpy's other branch, the same values
    want = np.linalg.norm(np.gradient(p, u, axis=0, edge_order=2), axis=1)
    np.testing.assert_allclose(speed_profile(p, u), want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("n", [2, 3, 400])
def test_path_error_is_the_vectorised_trapezoid(n):
    p, t = _walk(n + 10, n)
    ref = _walk(n + 20, 30)[0]
    d = distance_to_polyline(p, ref)
    d_mid = 0.5 * (d[1:] + d[:-1])
    got = integrated_path_error(p, t, ref)
    assert got.time_mm_s == pytest.approx(np.sum(d_mid * np.diff(t)), rel=1e-12)
    ds = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert got.arc_mm2 == pytest.approx(np.sum(d_mid * ds), rel=1e-12)


@pytest.mark.parametrize("seed", range(20))
def test_completion_time_is_the_vectorised_first_root(seed):
    p, t = _walk(seed, 300)
    c, r = p[int(np.random.default_rng(seed).integers(5, 300))] + 0.2, 0.5
    q0, dq = p[:-1] - c, np.diff(p, axis=0)
    a = np.einsum("ik,ik->i", dq, dq)
    b = np.einsum("ik,ik->i", q0, dq)
    c0 = np.einsum("ik,ik->i", q0, q0) - r * r
    disc = b * b - a * c0
    ok = (a > 0.0) & (disc >= 0.0) & (c0 > 0.0)
    s1 = np.full_like(a, np.inf)
    s1[ok] = (-b[ok] - np.sqrt(disc[ok])) / a[ok]
    hit = np.flatnonzero(ok & (s1 >= 0.0) & (s1 <= 1.0))
    if np.sum((p[0] - c) ** 2) <= r * r:
        want = 0.0
    elif hit.size == 0:
        want = np.nan
    else:
        k = int(hit[0])
        want = t[k] + s1[k] * (t[k + 1] - t[k]) - t[0]
    assert completion_time(p, t, c, r) == pytest.approx(want, rel=1e-12, nan_ok=True)
