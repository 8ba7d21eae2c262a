"""Potential field of eq. (6)-(8): formula, singularities, tick kernel, realignment."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cosurg.errors import ConfigError, DataError
from cosurg.planning.potential_field import FieldConfig, PotentialField


def force_by_hand(pts, target, p, k1, k2, ka, eps) -> np.ndarray:
    """eq. (6)-(8) written out point by point, with the documented guards."""
    h = sum(np.linalg.norm(pts[i + 1] - pts[i]) for i in range(len(pts) - 1)) / (len(pts) - 1)
    f = k1 * (target - p)
    best, n = math.inf, -1
    for i, pi in enumerate(pts):
        r2 = float(np.sum((pi - p) ** 2)) + eps**2
        f = f + k2 * h * (pi - p) / r2**1.5
        if r2 < best:
            best, n = r2, i
    last = n >= len(pts) - 1 or all(np.array_equal(q, pts[-1]) for q in pts[n:])
    if last:
        direction = (target - p) / np.linalg.norm(target - p)
    else:
        m = n + 1
        while np.array_equal(pts[m], pts[n]):
            m += 1
        direction = (pts[m] - pts[n]) / np.linalg.norm(pts[m] - pts[n])
    return f + ka / best * direction


def test_force_matches_hand_computation() -> None:
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 0], [2, 1, 0], [3, 1, 1]], float)
    pf = PotentialField(pts, config=FieldConfig(k_att1=0.3, k_att2=0.7, k_acc=2.0, eps_mm=1e-3))
    for p in ([0.5, 0.4, -0.2], [1.0, 0.1, 0.0], [2.9, 1.2, 1.3], [4.0, 2.0, 2.0]):
        expected = force_by_hand(pts, pts[-1], np.array(p), 0.3, 0.7, 2.0, 1e-3)
        np.testing.assert_allclose(pf.force(p), expected, rtol=1e-12)


def test_default_target_is_last_point_and_custom_target(helix) -> None:
    pts = helix(spacing_mm=1.0)
    np.testing.assert_array_equal(PotentialField(pts).target, pts[-1])
    pf = PotentialField(pts, target=[50.0, 50.0, 60.0], config=FieldConfig(k_att1=0.2))
    p = np.array([10.0, 10.0, 10.0])
    expected = force_by_hand(pts, pf.target, p, 0.2, 1.0, pf.k_acc, pf.eps_mm)
    np.testing.assert_allclose(pf.force(p), expected, rtol=1e-10)


def test_step_length_and_target_snap(helix) -> None:
    pf = PotentialField(helix())
    rng = np.random.default_rng(6)
    q = rng.uniform([20, 20, 0], [80, 80, 60], size=(200, 3))
    moved = np.linalg.norm(pf.step(q) - q, axis=1)
    np.testing.assert_allclose(moved, 0.25, rtol=1e-12)
    near = pf.target + np.array([0.1, -0.15, 0.05])
    np.testing.assert_array_equal(pf.step(near), pf.target)
    np.testing.assert_array_equal(pf.step(pf.target), pf.target)


def test_field_does_not_depend_on_sampling_density(helix) -> None:
    coarse, fine = PotentialField(helix(spacing_mm=0.5)), PotentialField(helix(spacing_mm=0.125))
    rng = np.random.default_rng(7)
    pts = helix(spacing_mm=0.5)
    q = pts[rng.integers(5, len(pts) - 5, 100)] + 2.0 * rng.normal(size=(100, 3))
    fc, ff = coarse.force(q), fine.force(q)
    far = coarse.path.closest(q).distance_mm > 1.0
    cos = np.einsum("ij,ij->i", fc, ff) / np.linalg.norm(fc, axis=1) / np.linalg.norm(ff, axis=1)
    assert far.sum() > 50
    assert np.degrees(np.arccos(np.clip(cos[far], -1, 1))).max() < 2.0
    # without the spacing normalisation the path pull would differ by 4x


@pytest.mark.parametrize(
    "p",
    [
        "on a point",
        "on a repeated point",
        "on the last point",
        "beyond the end",
        [np.nan, 1.0, 2.0],
        [np.inf, -np.inf, 0.0],
        [1e300, -1e300, 1e300],
    ],
)
def test_singularities_give_finite_force_and_step(helix, p: object) -> None:
    pts = helix(spacing_mm=1.0)
    pts = np.insert(pts, 30, pts[30], axis=0)
    pts = np.vstack([pts, pts[-1], pts[-1]])
    pf = PotentialField(pts)
    named = {
        "on a point": pts[10],
        "on a repeated point": pts[30],
        "on the last point": pts[-1] + [0.3, 0.0, 0.0],  # nearest is the (repeated) end
        "beyond the end": pts[-1] + 5.0 * (pts[-1] - pts[-4]),
    }
    q = np.asarray(named.get(p, p) if isinstance(p, str) else p, dtype=float)
    f = pf.force(q)
    assert f.shape == (3,) and np.all(np.isfinite(f))
    s = pf.step(q)
    assert np.all(np.isfinite(s))
    if np.any(np.isnan(q)):
        np.testing.assert_array_equal(f, 0.0)
        np.testing.assert_array_equal(s, pf.target)


def test_beyond_the_end_heads_for_the_target(helix) -> None:
    pts = helix(spacing_mm=0.25)
    pf = PotentialField(pts)
    p = pts[-1] + 3.0 * (pts[-1] - pts[-2]) / np.linalg.norm(pts[-1] - pts[-2])
    d0 = np.linalg.norm(p - pf.target)
    nxt = pf.step(p)
    assert np.linalg.norm(nxt - pf.target) < d0 - 0.2


finite_or_not = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=200, deadline=None)
@given(finite_or_not, finite_or_not, finite_or_not)
def test_force_is_finite_everywhere(helix, x: float, y: float, z: float) -> None:
    pf = PotentialField(helix(spacing_mm=2.0))
    assert np.all(np.isfinite(pf.force([x, y, z])))
    assert np.all(np.isfinite(pf.step([x, y, z])))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"k_att1": -1.0},
        {"k_acc": math.nan},
        {"step_length_mm": 0.0},
        {"eps_mm": -1.0},
    ],
)
def test_bad_configuration_raises(kwargs: dict) -> None:
    with pytest.raises(ConfigError, match=next(iter(kwargs))):
        FieldConfig(**kwargs)


@pytest.mark.parametrize("target", [[1.0, 2.0], [0.0, np.nan, 0.0]])
def test_bad_target_raises(helix, target: list) -> None:
    with pytest.raises(DataError, match="potential field target"):
        PotentialField(helix(spacing_mm=2.0), target=target)


def follow(pf: PotentialField, p: np.ndarray, max_steps: int) -> np.ndarray:
    """Iterate the field from p, (3,) or (B, 3), until every row is at the target.

    Returns (T, 3) or (T, B, 3); a row that has arrived stays at the target.
    """
    traj = [np.asarray(p, dtype=float)]
    for _ in range(max_steps):
        p = pf.step(p)
        traj.append(p)
        if np.all(p == pf.target):
            break
    return np.array(traj)


@pytest.mark.slow
def test_realignment_from_200_random_deviations(helix) -> None:
    """Issue #3, Sec. 2: 10 mm off the path in random directions, back and on to the target."""
    pts = helix(spacing_mm=0.25)
    pf = PotentialField(pts)
    path, h = pf.path, pf.step_length_mm
    rng = np.random.default_rng(2024)
    starts = rng.integers(0, len(pts), 200)
    dirs = rng.normal(size=(200, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    max_steps = int(4 * path.length_mm / h)
    trajs = follow(pf, pts[starts] + 10.0 * dirs, max_steps)  # (T, 200, 3), all at once
    for b, i in enumerate(starts):
        traj = trajs[:, b]
        assert np.array_equal(traj[-1], pf.target), f"start {i}: did not reach the target"
        c = path.closest(traj)
        back = np.maximum.accumulate(c.s_mm) - c.s_mm
        assert back.max() <= h, f"start {i}: moved {back.max():.3f} mm backwards along the path"
        inside = np.flatnonzero(c.distance_mm <= 0.5)
        assert inside.size, f"start {i}: never within 0.5 mm of the path"
        assert c.distance_mm[inside[0] :].max() <= 0.5, f"start {i}: left the path again"


def test_on_path_start_tracks_the_path(helix) -> None:
    pts = helix(spacing_mm=0.25)
    pf = PotentialField(pts)
    traj = follow(pf, pts[0].copy(), 2000)
    c = pf.path.closest(traj)
    assert np.array_equal(traj[-1], pf.target)
    assert c.distance_mm.max() < 0.05
    assert np.all(np.diff(c.s_mm) > 0.0)
    assert len(traj) - 1 == pytest.approx(pf.path.length_mm / 0.25, rel=0.02)
