"""Human-motion prediction: convergence, stability, Algorithm 2 iteration, robustness."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

from cosurg.control.prediction import ConstantVelocityPredictor, LMSConfig, LMSPredictor
from cosurg.errors import ConfigError, CosurgError

PAPER_OFFSET = np.array([255.0, -15.0, 370.0])  # the paper's start box, Sec. V-A [mm]


def _sinusoid(n: int, omega: float, amp: float = 10.0) -> np.ndarray:
    t = np.arange(n)
    return np.stack([amp * np.sin(omega * t), amp * np.cos(1.3 + omega * t), 0 * t], axis=1)


def _min_jerk_with_tremor(seed: int, n_segments: int = 40) -> np.ndarray:
    """Minimum-jerk point-to-point moves at 100 Hz, 30 um white tremor, paper-sized."""
    rng = np.random.default_rng(seed)
    p, segs = PAPER_OFFSET.copy(), []
    for _ in range(n_segments):
        q = p + rng.uniform(-20, 20, 3)
        s = np.arange(0, 1, 0.01 / rng.uniform(1.5, 3.0))[:, None]
        segs.append(p + (q - p) * (10 * s**3 - 15 * s**4 + 6 * s**5))
        p = q
    path = np.concatenate(segs)
    return path + rng.normal(0, 0.03, path.shape)


def _errors(pred: object, P: np.ndarray, m: int = 10) -> np.ndarray:
    """(T, m) Euclidean errors of the m-step predictions along P."""
    out, errs = np.empty((m, 3)), []
    for t in range(len(P) - m):
        pred.update(P[t])  # type: ignore[attr-defined]
        if t >= 1:
            pred.predict_into(out)  # type: ignore[attr-defined]
            errs.append(np.linalg.norm(out - P[t + 1 : t + 1 + m], axis=1))
    return np.array(errs)


@pytest.mark.parametrize(
    ("variant", "mu"), [("plain", 2e-3), ("nlms", 0.5), ("increment_nlms", 0.5)]
)
def test_two_taps_converge_to_the_ar2_solution_of_a_sinusoid(variant: str, mu: float) -> None:
    # A pure sinusoid obeys u(t+1) = 2 cos(w) u(t) - u(t-1), and so do its increments.
    omega = 2 * math.pi / 25
    P = _sinusoid(6000, omega)
    pred = LMSPredictor(LMSConfig(taps=2, mu=mu, variant=variant))  # type: ignore[arg-type]
    one_step = []
    for t in range(len(P) - 1):
        pred.update(P[t])
        if t >= 1:
            one_step.append(np.abs(pred.predict(1)[0] - P[t + 1]).max())
    np.testing.assert_allclose(pred.weights[:2], [[2 * math.cos(omega), -1.0]] * 2, atol=1e-3)
    err = np.array(one_step)
    assert err[-100:].mean() < 1e-2 * err[:100].mean()


def test_default_is_stable_at_paper_size_and_beats_constant_velocity() -> None:
    P = _min_jerk_with_tremor(seed=1, n_segments=50)
    assert len(P) > 10_000
    assert np.linalg.norm(P, axis=1).min() > 250
    lms = _errors(LMSPredictor(), P)
    cv = _errors(ConstantVelocityPredictor(), P)
    assert np.isfinite(lms).all()
    assert lms.max() < 10.0  # mm, over > 10^4 periods
    rmse = lambda e: np.sqrt((e[:, -1] ** 2).mean())  # noqa: E731
    assert rmse(lms) < rmse(cv)


def test_increment_form_is_blind_to_the_origin() -> None:
    P = _min_jerk_with_tremor(seed=2, n_segments=3) - PAPER_OFFSET
    a, b = LMSPredictor(), LMSPredictor()
    for p in P:
        a.update(p)
        b.update(p + PAPER_OFFSET)
    np.testing.assert_allclose(a.weights, b.weights, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.predict(10) + PAPER_OFFSET, b.predict(10), rtol=0, atol=1e-9)


def _reference(P: np.ndarray, taps: int, mu: float, eps: float, variant: str, m: int):
    """Step-by-step reference in NumPy, written from the docstring's equations."""
    w = np.full((3, taps), 1.0 / taps)
    signal = np.diff(P, axis=0) if variant == "increment_nlms" else P
    # Regressor warm start: increments before the first are 0; positions repeat P[0].
    if variant == "increment_nlms":
        hist = np.zeros((3, taps))
    else:
        hist = np.repeat(P[0][:, None], taps, axis=1)
    for u in signal if variant == "increment_nlms" else signal[1:]:
        u_hat = (w * hist).sum(axis=1)
        if variant == "plain":
            step = 2 * mu * (u - u_hat)
        else:
            step = mu * (u - u_hat) / (eps + (hist**2).sum(axis=1) + u**2)
        w = w + step[:, None] * hist
        hist = np.concatenate([u[:, None], hist[:, :-1]], axis=1)
    # Algorithm 2: iterate eq. (10), each prediction becoming the newest sample.
    preds = []
    for _ in range(m):
        y = (w * hist).sum(axis=1)
        preds.append(y)
        hist = np.concatenate([y[:, None], hist[:, :-1]], axis=1)
    preds_arr = np.array(preds)
    if variant == "increment_nlms":
        preds_arr = P[-1] + np.cumsum(preds_arr, axis=0)
    return w, preds_arr


@pytest.mark.parametrize(
    ("variant", "mu"), [("plain", 1e-7), ("nlms", 0.3), ("increment_nlms", 0.1)]
)
def test_k_step_predictions_match_a_step_by_step_reference(variant: str, mu: float) -> None:
    P = _min_jerk_with_tremor(seed=3, n_segments=2)[:300]
    pred = LMSPredictor(LMSConfig(taps=5, mu=mu, variant=variant, eps=1e-4))  # type: ignore[arg-type]
    for p in P:
        pred.update(p)
    w_ref, pred_ref = _reference(P, 5, mu, 1e-4, variant, m=12)
    np.testing.assert_allclose(pred.weights, w_ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(pred.predict(12), pred_ref, rtol=0, atol=1e-9)


def test_plain_lms_diverges_at_paper_size() -> None:
    # mu * ||x||^2 ~ 5e-5 * 4 * 380^2 >> 1: each update overshoots.
    P = _min_jerk_with_tremor(seed=4, n_segments=1)[:40]
    pred = LMSPredictor(LMSConfig(taps=4, mu=5e-5, variant="plain"))
    for p in P:
        pred.update(p)
    assert np.abs(pred.weights).max() > 1e10
    stable = LMSPredictor(LMSConfig(taps=4, variant="increment_nlms"))
    for p in P:
        stable.update(p)
    assert np.abs(stable.weights).max() < 10


def test_paper_literal_sign_diverges_where_the_corrected_one_converges() -> None:
    # Eq. (11) read literally: eps = u_hat - u, w += 2 mu eps x. Same mu, same data.
    P = _sinusoid(400, 2 * math.pi / 25)[:, 0]
    mu, taps = 1e-3, 2  # mu ||x||^2 ~ 0.2: well inside the stable range
    for sign, grows in ((-1.0, True), (1.0, False)):
        w = np.full(taps, 1.0 / taps)
        for t in range(taps, len(P)):
            x = P[t - taps : t][::-1]  # newest first
            w = w + 2 * mu * sign * (P[t] - w @ x) * x
        assert bool(np.abs(w).max() > 1e3) is grows


def test_linear_motion_is_predicted_exactly() -> None:
    # Constant increments: the error of the NLMS form shrinks by ~0.9 per period, and
    # any weights summing to 1 then predict exactly.
    v = np.array([0.1, -0.2, 0.05])
    P = PAPER_OFFSET + np.arange(400)[:, None] * v
    for pred in (LMSPredictor(), ConstantVelocityPredictor()):
        for p in P:
            pred.update(p)
        expected = P[-1] + np.arange(1, 11)[:, None] * v
        np.testing.assert_allclose(pred.predict(10), expected, rtol=0, atol=1e-9)


def test_non_finite_samples_are_replaced_by_the_last_finite_value() -> None:
    P = _min_jerk_with_tremor(seed=5, n_segments=2)[:200]
    bad = P.copy()
    bad[50, 0], bad[51] = np.nan, np.inf
    bad[52, 2] = -np.inf
    clean = bad.copy()
    clean[50, 0] = clean[49, 0]
    clean[51] = clean[50]
    clean[52, 2] = clean[51, 2]
    for make in (LMSPredictor, ConstantVelocityPredictor):
        a, b = make(), make()
        a.update([np.nan, 1.0, 2.0])  # before any finite sample: ignored
        for p, q in zip(bad, clean, strict=True):
            a.update(p)
            b.update(q)
            assert np.isfinite(a.predict(10)).all()
        np.testing.assert_array_equal(a.predict(10), b.predict(10))


def test_a_10mm_jump_keeps_predictions_finite_and_recovers() -> None:
    P = _min_jerk_with_tremor(seed=6, n_segments=3)
    P[200:] += [10.0, 0.0, 0.0]
    pred, out, worst = LMSPredictor(), np.empty((10, 3)), []
    for t, p in enumerate(P):
        pred.update(p)
        if t >= 1:
            worst.append(np.abs(pred.predict_into(out) - p).max())
    worst_arr = np.array(worst)
    assert np.isfinite(worst_arr).all()
    assert worst_arr[199:].max() < 100.0  # constant velocity: 100 mm
    assert worst_arr[230:].max() < 5.0


def test_determinism_and_reset() -> None:
    P = _min_jerk_with_tremor(seed=7, n_segments=2)
    a, b = LMSPredictor(), LMSPredictor()
    for p in P:
        a.update(p)
        b.update(p)
    first = a.predict(10)
    np.testing.assert_array_equal(first, b.predict(10))
    a.reset()
    with pytest.raises(CosurgError, match="before any"):
        a.predict(3)
    for p in P:
        a.update(p)
    np.testing.assert_array_equal(a.predict(10), first)


def test_tick_methods_allocate_no_arrays() -> None:
    P = _min_jerk_with_tremor(seed=8, n_segments=2)
    out = np.empty((10, 3))
    rows = list(P[50:1050])  # row views made before tracing
    for pred in (LMSPredictor(), ConstantVelocityPredictor()):
        for p in P[:50]:
            pred.update(p)
        for tick in (pred.update, lambda p: pred.predict_into(out)):  # noqa: B023
            tracemalloc.start()
            base = tracemalloc.get_traced_memory()[0]
            tracemalloc.reset_peak()
            for p in rows:
                tick(p)
            current, peak = tracemalloc.get_traced_memory()
            tracemalloc.stop()
            # Interpreter temporaries only (a float, a zip iterator): a (10, 3) array
            # alone would take 352 bytes, and nothing may be retained.
            assert peak - base < 512, type(pred).__name__
            assert current - base < 64, type(pred).__name__


def test_bad_arguments_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="variant"):
        LMSPredictor(LMSConfig(variant="rls"))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="mu"):
        LMSPredictor(LMSConfig(mu=2.5))
    with pytest.raises(ConfigError, match="mu"):
        LMSPredictor(LMSConfig(mu=-1e-3, variant="plain"))
    with pytest.raises(ConfigError, match="taps"):
        LMSPredictor(LMSConfig(taps=0))
