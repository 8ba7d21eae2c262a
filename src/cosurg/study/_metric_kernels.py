"""Compiled metric kernels (numba): distance of points to a polyline, prediction error.

Used by :mod:`cosurg.study.metrics` (imported there on first use: it imports numba).

Distance (:func:`distance_to_segments`), exact: the minimum over every segment of the
same per-segment arithmetic as a full scan. Segments are grouped in blocks of
:data:`BLOCK`; a block whose bounding box is farther than the best distance so far
(with a relative margin far above rounding) cannot hold the minimum and is skipped.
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
    n_blk = (n_seg + BLOCK - 1) // BLOCK
    box = np.empty((n_blk, 6))
    for b in range(n_blk):
        for k in range(3):
            box[b, k], box[b, 3 + k] = np.inf, -np.inf
        for j in range(b * BLOCK, min(n_seg, (b + 1) * BLOCK)):
            for k in range(3):
                lo = min(a[j, k], a[j, k] + ab[j, k])
                hi = max(a[j, k], a[j, k] + ab[j, k])
                box[b, k] = min(box[b, k], lo)
                box[b, 3 + k] = max(box[b, 3 + k], hi)
    start = 0
    for i in range(p.shape[0]):
        qx, qy, qz = p[i, 0], p[i, 1], p[i, 2]
        best = _block_min(qx, qy, qz, start, a, ab, inv_len2, np.inf)
        best_blk = start
        for b in range(n_blk):
            if b == start:
                continue
            ex = max(box[b, 0] - qx, 0.0, qx - box[b, 3])
            ey = max(box[b, 1] - qy, 0.0, qy - box[b, 4])
            ez = max(box[b, 2] - qz, 0.0, qz - box[b, 5])
            if ex * ex + ey * ey + ez * ez > best * (1.0 + _MARGIN):
                continue
            m = _block_min(qx, qy, qz, b, a, ab, inv_len2, best)
            if m < best:
                best, best_blk = m, b
        start = best_blk
        out[i] = math.sqrt(best)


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
