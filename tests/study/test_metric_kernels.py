"""The metrics' compiled and cached parts against the library calls and formulas they replace."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import butter, sosfiltfilt

from cosurg.study.metrics import _filtfilt_even, prediction_error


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
