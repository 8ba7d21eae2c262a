"""Compiled metric kernels (numba): distance of points to a polyline, prediction error.

Used by :mod:`cosurg.study.metrics` (imported there on first use: it imports numba).

Distance (:func:`distance_to_segments`), exact: the minimum over every segment of the
same per-segment arithmetic as a full scan. Segments are grouped in blocks of
:data:`BLOCK`, and blocks in groups of :data:`SUPER`; a block (or group) whose bounding
box is farther than the best distance so far (with a relative margin far above
rounding) cannot hold the minimum and is skipped.
Each point starts from the block that held the previous point's minimum (a tool path
moves continuously), so most blocks are skipped.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

BLOCK = 16
SUPER = 8  # blocks per second-level box
_MARGIN = 1e-9  # relative slack of the box test, against rounding in either distance


@njit(cache=True, error_model="numpy", nogil=True)
def distance_to_segments(
    p: FloatArray, a: FloatArray, ab: FloatArray, inv_len2: FloatArray, out: FloatArray
) -> None:
    """Distance from each point p (N, 3) to the nearest segment a_j + u ab_j, u in [0, 1].

    Args:
        p: (N, 3) points; a, ab: (S, 3) segment starts and vectors; inv_len2: (S,)
            1 / |ab_j|^2 (0 for zero-length segments); out: (N,) distances.
    """
    n_seg = a.shape[0]
    seg = np.empty((n_seg, 6))  # each segment's box
    for j in range(n_seg):
        for k in range(3):
            e = a[j, k] + ab[j, k]
            seg[j, k], seg[j, 3 + k] = min(a[j, k], e), max(a[j, k], e)
    box = _merge_boxes(seg, BLOCK)
    sup = _merge_boxes(box, SUPER)  # boxes of SUPER blocks' boxes
    n_blk, n_sup = box.shape[0], sup.shape[0]
    start = 0
    for i in range(p.shape[0]):
        qx, qy, qz = p[i, 0], p[i, 1], p[i, 2]
        best = _block_min(qx, qy, qz, start, a, ab, inv_len2, np.inf)
        best_blk = start
        for g in range(n_sup):
            if _box_d2(qx, qy, qz, sup, g) > best * (1.0 + _MARGIN):
                continue
            for b in range(g * SUPER, min(n_blk, (g + 1) * SUPER)):
                if b == start or _box_d2(qx, qy, qz, box, b) > best * (1.0 + _MARGIN):
                    continue
                m = _block_min(qx, qy, qz, b, a, ab, inv_len2, best)
                if m < best:
                    best, best_blk = m, b
        start = best_blk
        out[i] = math.sqrt(best)


@njit(cache=True, error_model="numpy", nogil=True)
def _merge_boxes(boxes: FloatArray, per: int) -> FloatArray:
    """(ceil(n / per), 6) boxes, each bounding ``per`` consecutive rows of boxes (n, 6)
    (lo x, y, z, hi x, y, z)."""
    n = boxes.shape[0]
    out = np.empty(((n + per - 1) // per, 6))
    for g in range(out.shape[0]):
        for k in range(3):
            out[g, k], out[g, 3 + k] = np.inf, -np.inf
        for b in range(g * per, min(n, (g + 1) * per)):
            for k in range(3):
                out[g, k] = min(out[g, k], boxes[b, k])
                out[g, 3 + k] = max(out[g, 3 + k], boxes[b, 3 + k])
    return out


@njit(cache=True, error_model="numpy", nogil=True)
def _box_d2(qx: float, qy: float, qz: float, box: FloatArray, b: int) -> float:
    """Squared distance from q to box b (lo x, y, z, hi x, y, z)."""
    ex = max(box[b, 0] - qx, 0.0, qx - box[b, 3])
    ey = max(box[b, 1] - qy, 0.0, qy - box[b, 4])
    ez = max(box[b, 2] - qz, 0.0, qz - box[b, 5])
    return ex * ex + ey * ey + ez * ez


@njit(cache=True, error_model="numpy", nogil=True)
def distance_to_polyline_into(p: FloatArray, ref: FloatArray, out: FloatArray) -> None:
    """Distance from each point p (N, 3) to the polyline ref (M, 3), M >= 2, into out (N,)."""
    n_seg = ref.shape[0] - 1
    a = np.empty((n_seg, 3))
    ab = np.empty((n_seg, 3))
    inv_len2 = np.empty(n_seg)
    for j in range(n_seg):
        for k in range(3):
            a[j, k] = ref[j, k]
            ab[j, k] = ref[j + 1, k] - ref[j, k]
        len2 = ab[j, 0] * ab[j, 0] + ab[j, 1] * ab[j, 1] + ab[j, 2] * ab[j, 2]
        inv_len2[j] = 1.0 / len2 if len2 > 0.0 else 0.0
    distance_to_segments(p, a, ab, inv_len2, out)


@njit(cache=True, error_model="numpy", nogil=True)
def _block_min(
    qx: float, qy: float, qz: float, b: int, a: FloatArray, ab: FloatArray,
    inv_len2: FloatArray, best: float,
) -> float:  # fmt: skip
    for j in range(b * BLOCK, min(a.shape[0], (b + 1) * BLOCK)):
        d0, d1, d2 = qx - a[j, 0], qy - a[j, 1], qz - a[j, 2]
        u = d0 * ab[j, 0]
        u += d1 * ab[j, 1]
        u += d2 * ab[j, 2]
        u *= inv_len2[j]
        u = 0.0 if u < 0.0 else 1.0 if u > 1.0 else u
        d0 -= u * ab[j, 0]
        d1 -= u * ab[j, 1]
        d2 -= u * ab[j, 2]
        s = d0 * d0 + d1 * d1
        s += d2 * d2
        best = s if s < best else best
    return best


@njit(cache=True, error_model="numpy", nogil=True)
def prediction_error_sum(pred: FloatArray, real: FloatArray) -> tuple[float, int]:
    """Sum and count of |pred[i, j] - real[i + j + 1]| over the pairs inside the record
    with a finite error (:func:`cosurg.study.metrics.prediction_error`)."""
    n, k = pred.shape[0], pred.shape[1]
    total, count = 0.0, 0
    for i in range(n):
        for j in range(min(k, n - 1 - i)):
            dx = pred[i, j, 0] - real[i + j + 1, 0]
            dy = pred[i, j, 1] - real[i + j + 1, 1]
            dz = pred[i, j, 2] - real[i + j + 1, 2]
            e = math.sqrt(dx * dx + dy * dy + dz * dz)
            if math.isfinite(e):
                total += e
                count += 1
    return total, count


@njit(cache=True, error_model="numpy", nogil=True)
def sosfilt(sos: FloatArray, x: FloatArray, zi: FloatArray, out: FloatArray) -> None:
    """``scipy.signal.sosfilt(sos, x, zi=zi)[0]`` of a 1-D ``x`` into ``out`` (``zi`` is
    updated): the cascade of direct-form-II-transposed biquads, in scipy's operation order."""
    n_sec = sos.shape[0]
    for n in range(x.shape[0]):
        x_cur = x[n]
        for s in range(n_sec):
            x_new = sos[s, 0] * x_cur + zi[s, 0]
            zi[s, 0] = sos[s, 1] * x_cur - sos[s, 4] * x_new + zi[s, 1]
            zi[s, 1] = sos[s, 2] * x_cur - sos[s, 5] * x_new
            x_cur = x_new
        out[n] = x_cur


@njit(cache=True, error_model="numpy", nogil=True)
def path_integrals(p: FloatArray, t: FloatArray, d: FloatArray) -> tuple[float, float]:
    """Trapezoid integrals of the distances d (N,) over time t (N,) and over the arc
    length of p (N, 3): (∫ d dt, ∫ d ds) (:func:`cosurg.study.metrics.integrated_path_error`)."""
    time_int = arc_int = 0.0
    for i in range(1, p.shape[0]):
        d_mid = 0.5 * (d[i] + d[i - 1])
        dx, dy, dz = p[i, 0] - p[i - 1, 0], p[i, 1] - p[i - 1, 1], p[i, 2] - p[i - 1, 2]
        time_int += d_mid * (t[i] - t[i - 1])
        arc_int += d_mid * math.sqrt(dx * dx + dy * dy + dz * dz)
    return time_int, arc_int


@njit(cache=True, error_model="numpy", nogil=True)
def first_entry(p: FloatArray, t: FloatArray, c: FloatArray, r: float) -> float:
    """Time after t[0] where the piecewise-linear path p (N, 3) first reaches the sphere
    |x - c| <= r: 0.0 if p[0] is inside, NaN if never
    (:func:`cosurg.study.metrics.completion_time`)."""
    r2 = r * r
    q0x, q0y, q0z = p[0, 0] - c[0], p[0, 1] - c[1], p[0, 2] - c[2]
    if q0x * q0x + q0y * q0y + q0z * q0z <= r2:
        return 0.0
    for i in range(p.shape[0] - 1):
        qx, qy, qz = p[i, 0] - c[0], p[i, 1] - c[1], p[i, 2] - c[2]
        dx, dy, dz = p[i + 1, 0] - p[i, 0], p[i + 1, 1] - p[i, 1], p[i + 1, 2] - p[i, 2]
        # |q + s d|^2 = r^2 -> a s^2 + 2 b s + c0 = 0, the first root s in [0, 1]
        a = dx * dx + dy * dy + dz * dz
        b = qx * dx + qy * dy + qz * dz
        c0 = qx * qx + qy * qy + qz * qz - r2
        disc = b * b - a * c0
        if a > 0.0 and disc >= 0.0 and c0 > 0.0:
            s = (-b - math.sqrt(disc)) / a
            if 0.0 <= s <= 1.0:
                return t[i] + s * (t[i + 1] - t[i]) - t[0]
    return np.nan


@njit(cache=True, error_model="numpy", nogil=True)
def gradient_speed(p: FloatArray, t: FloatArray, out: FloatArray) -> None:
    """|dp/dt| (N,) of p (N, 3), N >= 3, at times t: ``numpy.gradient(p, t, axis=0,
    edge_order=2)``'s second-order differences for non-uniform spacing, then the norm
    (:func:`cosurg.study.metrics.speed_profile`)."""
    n = p.shape[0]
    for i in range(n):
        if i == 0:
            h1, h2 = t[1] - t[0], t[2] - t[1]
            a = -(2.0 * h1 + h2) / (h1 * (h1 + h2))
            b = (h1 + h2) / (h1 * h2)
            c = -h1 / (h2 * (h1 + h2))
            j = 0
        elif i == n - 1:
            h1, h2 = t[n - 2] - t[n - 3], t[n - 1] - t[n - 2]
            a = h2 / (h1 * (h1 + h2))
            b = -(h2 + h1) / (h1 * h2)
            c = (2.0 * h2 + h1) / (h2 * (h1 + h2))
            j = n - 3
        else:
            h1, h2 = t[i] - t[i - 1], t[i + 1] - t[i]
            a = -h2 / (h1 * (h1 + h2))
            b = (h2 - h1) / (h1 * h2)
            c = h1 / (h2 * (h1 + h2))
            j = i - 1
        s = 0.0
        for k in range(3):
            g = a * p[j, k] + b * p[j + 1, k] + c * p[j + 2, k]
            s += g * g
        out[i] = math.sqrt(s)


@njit(cache=True, error_model="numpy", nogil=True)
def spectral_arc(spec: NDArray[np.complex128], df_hz: float, fc_hz: float, th: float) -> float:
    """SPARC from the zero-padded spectrum ``spec`` (rfft bins df_hz apart): minus the
    arc length of |spec| / max |spec| over the bins <= fc_hz from the first to the last
    reaching ``th``, frequency normalised by that range; NaN if max |spec| is 0, -inf
    if fewer than 2 bins reach ``th`` (:func:`cosurg.study.metrics.sparc`).
    |z| is sqrt(re² + im²), not hypot (slower; the same to an ulp here)."""
    n = spec.shape[0]
    peak2 = 0.0
    for i in range(n):
        z = spec[i]
        peak2 = max(peak2, z.real * z.real + z.imag * z.imag)
    if peak2 == 0.0:
        return np.nan
    peak = math.sqrt(peak2)
    first = last = -1
    for i in range(n):
        if i * df_hz > fc_hz:
            break
        z = spec[i]
        if math.sqrt(z.real * z.real + z.imag * z.imag) / peak >= th:
            first = i if first < 0 else first
            last = i
    if first < 0 or last == first:
        return -np.inf
    span = last * df_hz - first * df_hz
    arc = 0.0
    z = spec[first]
    m_prev = math.sqrt(z.real * z.real + z.imag * z.imag) / peak
    for i in range(first + 1, last + 1):
        z = spec[i]
        m = math.sqrt(z.real * z.real + z.imag * z.imag) / peak
        df = (i * df_hz - (i - 1) * df_hz) / span
        dm = m - m_prev
        arc += math.sqrt(df * df + dm * dm)
        m_prev = m
    return -arc


@njit(cache=True, error_model="numpy", nogil=True)
def hold_stats(
    alpha: FloatArray, rule: NDArray[np.int64], t: FloatArray
) -> tuple[float, float, int]:
    """Zero-order-hold mean of alpha, its time share above 0.5, and the number of
    changes of ``rule`` (:func:`cosurg.study.metrics.alpha_stats`)."""
    total = mean = above = 0.0
    for i in range(alpha.shape[0] - 1):
        w = t[i + 1] - t[i]
        total += w
        mean += alpha[i] * w
        if alpha[i] > 0.5:
            above += w
    switches = 0
    for i in range(1, rule.shape[0]):
        if rule[i] != rule[i - 1]:
            switches += 1
    return mean / total, above / total, switches


@njit(cache=True, error_model="numpy", nogil=True)
def finite_increasing(t: FloatArray) -> bool:
    """Whether t (N,) is finite and strictly increasing."""
    for i in range(t.shape[0]):
        if not math.isfinite(t[i]) or (i and not t[i] > t[i - 1]):
            return False
    return True
