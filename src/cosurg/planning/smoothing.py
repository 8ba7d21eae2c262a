"""Smoothing of a planned path and its curvature (Sec. II-B, Fig. 2a).

The greedy LfD policy gives a jagged path through grid-cell centres. It is
smoothed in two steps, as in the paper:

1. each axis is convolved with the kernel [0.25, 0.5, 0.25]; the two endpoints
   are kept;
2. a cubic spline (``scipy.interpolate.CubicSpline``) is fitted through the
   convolved points and resampled at an even arc-length spacing.

Choices the paper leaves open:

* The spline is parametrised by the cumulative chord length of its knots (mm),
  which follows the geometry rather than the (arbitrary) point index and so
  does not overshoot where knots are unevenly spaced.
* The boundary condition is ``"natural"`` (zero second derivative at both
  ends). Among all C2 interpolants, the natural spline minimises the bending
  energy, the integral of the squared second derivative, so it adds no curvature
  of its own at the ends. ``"not-a-knot"`` (scipy's default) extrapolates the
  end cubic and can bend the ends of a short path, and ``"clamped"`` would need
  end tangents we do not know.
* The default spacing is 0.25 mm, the potential-field step length of Sec. II-B.
  Then one step of the robot along the field moves it by at most about one path
  point, and the progress along the path changes smoothly.
* Repeated points (zero-length chords) are dropped before the convolution and
  again before the spline, where they would make the chord parameter repeat.

Curvature estimator. :func:`min_curvature_radius` uses the circumradius of
each consecutive triple of points (the inverse of the discrete Menger
curvature). On a circle this gives exactly the circle's radius. On a
polyline sampled at spacing h it gives about ``h / (2 sin(phi / 2))`` at a
corner that turns by phi. This value shrinks towards the true value, 0, as h
shrinks. It comes from linear interpolation of cell centres and is why the
paper's value for linear interpolation is so small. For a fair comparison,
:func:`compare_smoothing` resamples all three variants at the same spacing
before it estimates their radii.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline

from cosurg.errors import ConfigError, DataError
from cosurg.validate import as_points_mm

FloatArray = NDArray[np.float64]

KERNEL = (0.25, 0.5, 0.25)
"""The paper's smoothing kernel (Sec. II-B)."""

DEFAULT_SPACING_MM = 0.25
"""Default resampling spacing [mm]: the potential-field step length."""

BC_TYPE = "natural"
"""Spline boundary condition (see the module docstring)."""

_REPEAT_TOL_MM = 1e-9  # chords shorter than this count as zero-length
_DENSE_PER_SPACING = 16  # dense samples per output spacing for the arc-length table


class SmoothingComparison(NamedTuple):
    """Minimum curvature radii [mm] of the paper's three variants (Sec. II-B)."""

    linear_mm: float
    """Linear interpolation of the points."""
    cubic_mm: float
    """Cubic spline through the points, without the convolution."""
    conv_cubic_mm: float
    """Convolution, then cubic spline (:func:`smooth_path`)."""


def _check_spacing(spacing_mm: float) -> float:
    s = float(spacing_mm)
    if not (np.isfinite(s) and s > 0.0):
        raise ConfigError(f"spacing_mm: expected a finite value > 0 mm, got {spacing_mm!r}")
    return s


def _drop_repeats(p: FloatArray) -> FloatArray:
    """Drop each point of an (N, 3) path within ``_REPEAT_TOL_MM`` of its predecessor."""
    chord = np.linalg.norm(np.diff(p, axis=0), axis=1)
    return p[np.concatenate(([True], chord > _REPEAT_TOL_MM))]


def convolve_path(points: ArrayLike) -> FloatArray:
    """Convolve each axis with [0.25, 0.5, 0.25], keeping both endpoints (Sec. II-B).

    Args:
        points: (N, 3) path [mm], N >= 2.

    Returns:
        (N, 3) smoothed path [mm]; row 0 and row N-1 equal the input's.
    """
    p = as_points_mm(points, "points")
    out = p.copy()
    k0, k1, k2 = KERNEL
    out[1:-1] = k0 * p[:-2] + k1 * p[1:-1] + k2 * p[2:]
    return out


def cubic_spline(points: ArrayLike) -> CubicSpline:
    """Cubic spline through the points, parametrised by cumulative chord length.

    Repeated points are dropped first. The knots are ``spline.x`` [mm of
    chord length], with ``spline(spline.x)`` equal to the (deduplicated) points.

    Args:
        points: (N, 3) knots [mm], at least 2 distinct.

    Returns:
        A ``CubicSpline`` with ``"natural"`` ends, mapping chord length [mm] to
        positions (3,) [mm].
    """
    p = _drop_repeats(as_points_mm(points, "points"))
    if p.shape[0] < 2:
        raise DataError("points: need at least 2 distinct points, got all equal")
    t = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))))
    return CubicSpline(t, p, bc_type=BC_TYPE)


def _resample_even(curve_t: FloatArray, curve_p: FloatArray, spacing_mm: float) -> FloatArray:
    """Parameter values at an even arc-length spacing along a densely sampled curve.

    ``curve_t`` (M,) increasing parameters and ``curve_p`` (M, 3) their points;
    the arc length is the cumulative chord of the dense samples. The number of
    intervals is ``ceil(L / spacing_mm)``, so the actual spacing is
    ``L / ceil(L / spacing_mm) <= spacing_mm`` and both ends are kept.
    """
    s = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(curve_p, axis=0), axis=1))))
    n = max(1, int(np.ceil(s[-1] / spacing_mm - 1e-9)))
    return np.interp(np.linspace(0.0, s[-1], n + 1), s, curve_t)


def resample_polyline(points: ArrayLike, spacing_mm: float = DEFAULT_SPACING_MM) -> FloatArray:
    """Linear interpolation of a path, resampled at an even arc-length spacing.

    Args:
        points: (N, 3) path [mm], at least 2 distinct points.
        spacing_mm: largest spacing [mm]; the actual one is
            ``L / ceil(L / spacing_mm)`` for a path of length L.

    Returns:
        (K, 3) points [mm] with the input's first and last points as endpoints.
    """
    spacing_mm = _check_spacing(spacing_mm)
    p = _drop_repeats(as_points_mm(points, "points"))
    if p.shape[0] < 2:
        raise DataError("points: need at least 2 distinct points, got all equal")
    s = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))))
    s_new = _resample_even(s, p, spacing_mm)
    out = np.stack([np.interp(s_new, s, p[:, i]) for i in range(3)], axis=1)
    out[0], out[-1] = p[0], p[-1]
    return out


def smooth_path(
    points: ArrayLike, spacing_mm: float = DEFAULT_SPACING_MM, *, convolve: bool = True
) -> FloatArray:
    """Smooth a path as in Sec. II-B: kernel convolution, then a resampled cubic spline.

    Args:
        points: (N, 3) raw path [mm], e.g. cell centres of a policy rollout;
            at least 2 distinct points. Repeated points are dropped.
        spacing_mm: largest spacing of the output [mm]. The output is evenly
            spaced in arc length at ``L / ceil(L / spacing_mm)``.
        convolve: apply the [0.25, 0.5, 0.25] convolution first (the paper's
            method). ``False`` gives the paper's "cubic without convolution".

    Returns:
        (K, 3) smoothed path [mm]. Its first and last rows are exactly the
        input's first and last points.
    """
    spacing_mm = _check_spacing(spacing_mm)
    p = _drop_repeats(as_points_mm(points, "points"))
    if p.shape[0] < 2:
        raise DataError("points: need at least 2 distinct points, got all equal")
    knots = convolve_path(p) if convolve else p
    spline = cubic_spline(knots)
    t_end = float(spline.x[-1])
    n_dense = max(2, int(np.ceil(_DENSE_PER_SPACING * t_end / spacing_mm)) + 1)
    t_dense = np.linspace(0.0, t_end, n_dense)
    t_even = _resample_even(t_dense, spline(t_dense), spacing_mm)
    out: FloatArray = spline(t_even)
    out[0], out[-1] = p[0], p[-1]  # exact, not the spline's rounding at the ends
    return out


def curvature_radii(points: ArrayLike) -> FloatArray:
    """Circumradius of every consecutive triple of points [mm].

    For the triple (p[i-1], p[i], p[i+1]) with a = p[i] - p[i-1] and
    b = p[i+1] - p[i], the radius is ``|a| |b| |a + b| / (2 |a x b|)``.
    Collinear triples give ``inf`` when the path goes on, and 0 when it reverses.

    Args:
        points: (N, 3) path [mm], N >= 2. Repeated points are dropped first.

    Returns:
        (M - 2,) radii [mm] for the M distinct points (empty if M < 3).
    """
    p = _drop_repeats(as_points_mm(points, "points"))
    a, b = np.diff(p[:-1], axis=0), np.diff(p[1:], axis=0)
    num = np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) * np.linalg.norm(a + b, axis=1)
    den = 2.0 * np.linalg.norm(np.cross(a, b), axis=1)
    straight = np.where(np.einsum("ij,ij->i", a, b) > 0.0, np.inf, 0.0)
    safe = np.where(den > 0.0, den, 1.0)
    return np.where(den > 0.0, num / safe, straight)


def min_curvature_radius(points: ArrayLike) -> float:
    """Smallest radius of curvature along a path [mm].

    Estimated as the smallest circumradius of consecutive triples of points
    (see :func:`curvature_radii` and the module docstring). The value depends
    on how densely the path is sampled wherever the path has a corner, so
    compare paths at the same spacing (:func:`compare_smoothing` does).

    Args:
        points: (N, 3) path [mm], N >= 2.

    Returns:
        The minimum radius [mm]; ``inf`` for a straight path or fewer than 3
        distinct points.
    """
    r = curvature_radii(points)
    return float(r.min()) if r.size else float("inf")


def compare_smoothing(
    points: ArrayLike, spacing_mm: float = DEFAULT_SPACING_MM
) -> SmoothingComparison:
    """Minimum curvature radii [mm] of the paper's three variants (Sec. II-B).

    Every variant is resampled at the same even arc-length spacing before its
    radius is estimated: linear interpolation, cubic spline without the
    convolution, and convolution plus cubic spline.

    Args:
        points: (N, 3) raw path [mm], e.g. cell centres.
        spacing_mm: resampling spacing [mm].

    Returns:
        The three minimum curvature radii [mm].
    """
    return SmoothingComparison(
        linear_mm=min_curvature_radius(resample_polyline(points, spacing_mm)),
        cubic_mm=min_curvature_radius(smooth_path(points, spacing_mm, convolve=False)),
        conv_cubic_mm=min_curvature_radius(smooth_path(points, spacing_mm)),
    )
