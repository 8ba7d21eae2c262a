"""Path: closest point on the polyline, tangent, arc-length progress."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cosurg.errors import DataError
from cosurg.planning.polyline import Polyline


def brute_closest(points: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance and arc length of the closest point, by checking every segment."""
    a, d = points[:-1], np.diff(points, axis=0)
    dd = np.einsum("ij,ij->i", d, d)
    rel = q[:, None, :] - a[None]
    t = np.einsum("mnk,nk->mn", rel, d) / np.where(dd > 0, dd, 1.0)
    t = np.clip(np.where(dd > 0, t, 0.0), 0.0, 1.0)
    foot = a[None] + t[..., None] * d[None]
    dist = np.linalg.norm(q[:, None, :] - foot, axis=-1)
    j = np.argmin(dist, axis=1)
    s = np.concatenate([[0.0], np.cumsum(np.sqrt(dd))])
    rows = np.arange(len(q))
    return dist[rows, j], s[j] + t[rows, j] * np.sqrt(dd[j])


@pytest.fixture(scope="module")
def bent(helix) -> np.ndarray:
    p = helix(300)
    return np.insert(p, [100, 100, 200], p[[100, 100, 200]], axis=0)  # repeated points


def test_closest_matches_brute_force(bent: np.ndarray) -> None:
    path = Polyline(bent)
    rng = np.random.default_rng(3)
    q = bent[rng.integers(0, len(bent), 400)] + rng.normal(scale=6.0, size=(400, 3))
    c = path.closest(q)
    dist, s = brute_closest(bent, q)
    np.testing.assert_allclose(c.distance_mm, dist, atol=1e-9)
    np.testing.assert_allclose(c.s_mm, s, atol=1e-8)
    np.testing.assert_allclose(np.linalg.norm(q - c.point, axis=1), dist, atol=1e-9)
    np.testing.assert_allclose(path.point_at(c.s_mm), c.point, atol=1e-9)
    np.testing.assert_allclose(c.fraction, c.s_mm / path.length_mm)
    np.testing.assert_allclose(np.linalg.norm(c.tangent, axis=1), 1.0)


def test_closest_is_on_segments_not_only_vertices() -> None:
    path = Polyline([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 10.0, 0.0]])
    c = path.closest([4.0, 3.0, 0.0])
    np.testing.assert_allclose(c.point, [4.0, 0.0, 0.0])
    assert c.distance_mm == pytest.approx(3.0)
    assert c.s_mm == pytest.approx(4.0)
    assert c.fraction == pytest.approx(0.2)
    np.testing.assert_allclose(c.tangent, [1.0, 0.0, 0.0])
    c = path.closest([[12.0, 7.0, 1.0]])
    np.testing.assert_allclose(c.point, [[10.0, 7.0, 0.0]])
    assert c.s_mm[0] == pytest.approx(17.0)
    np.testing.assert_allclose(c.tangent, [[0.0, 1.0, 0.0]])


def test_repeated_points_have_finite_tangents() -> None:
    p = np.array([[0, 0, 0], [0, 0, 0], [1, 0, 0], [1, 0, 0], [1, 2, 0], [1, 2, 0]], float)
    path = Polyline(p)
    np.testing.assert_allclose(
        path.tangents, [[1, 0, 0], [1, 0, 0], [0, 1, 0], [0, 1, 0], [0, 1, 0]]
    )
    c = path.closest([[0.0, 0.0, 0.0], [1.0, 2.0, 5.0]])
    assert np.all(np.isfinite(c.tangent))
    np.testing.assert_allclose(c.s_mm, [0.0, 3.0])


@pytest.mark.parametrize(
    "points",
    [np.zeros((1, 3)), np.zeros((4, 2)), np.ones((3, 3)), [[0, 0, 0], [np.nan, 0, 0]]],
)
def test_invalid_paths_raise(points: object) -> None:
    with pytest.raises(DataError):
        Polyline(points)  # type: ignore[arg-type]


def test_invalid_queries_raise(helix) -> None:
    path = Polyline(helix(20))
    with pytest.raises(DataError):
        path.closest([np.nan, 0.0, 0.0])
    with pytest.raises(DataError):
        path.closest([0.0, 0.0])


coord = st.floats(-200.0, 200.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(coord, coord, coord), min_size=1, max_size=5))
def test_closest_property(helix, qs: list[tuple[float, float, float]]) -> None:
    pts = helix(50)
    path = Polyline(pts)
    q = np.array(qs)
    c = path.closest(q)
    dist, _ = brute_closest(pts, q)
    np.testing.assert_allclose(c.distance_mm, dist, atol=1e-9)
    # never further than the nearest vertex, and the answer lies on the path
    assert np.all(c.distance_mm <= np.linalg.norm(q[:, None] - pts[None], axis=-1).min(1) + 1e-9)
    assert np.all(path.closest(c.point).distance_mm < 1e-9)
    assert np.all((c.fraction >= 0.0) & (c.fraction <= 1.0))
