"""A planned path as a polyline in the task frame (mm): closest point, tangent, progress.

The closest point is on the polyline itself (on its segments), not only at its
vertices. :meth:`Polyline.closest` takes arrays of positions: a ``cKDTree`` over the
vertices gives the nearest-vertex distance ``d_v``; the closest point on any segment
lies within ``d_v + L_max / 2`` of the query (its nearer endpoint is at most half a
segment away from it), so only segments next to the vertices in that ball are
checked, all in NumPy. The answer is exact. The control tick's single-position
query is compiled (``cosurg.control._kernels.closest``, tested against this one).

Zero-length segments (repeated points) are allowed: their closest point is their
vertex, and their tangent is that of the next segment of non-zero length (the
previous one at the end of the path).
"""

from __future__ import annotations

import itertools
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from cosurg.errors import DataError
from cosurg.validate import as_points_mm

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


class Closest(NamedTuple):
    """Closest points on a path for positions of shape (..., 3).

    Attributes:
        point: (..., 3) closest point on the polyline [mm].
        distance_mm: (...) distance from the position to it [mm].
        tangent: (..., 3) unit tangent of the path there.
        s_mm: (...) arc length from the start of the path to it [mm].
        fraction: (...) ``s_mm / length_mm``, in [0, 1].
        segment: (...) index of the segment it lies on, in [0, N - 2].
    """

    point: FloatArray
    distance_mm: FloatArray
    tangent: FloatArray
    s_mm: FloatArray
    fraction: FloatArray
    segment: IntArray


def segment_tangents(points: FloatArray) -> FloatArray:
    """Unit direction of each segment; zero-length ones borrow a neighbour's.

    Args:
        points: (N, 3) polyline vertices [mm], N >= 2, not all equal.

    Returns:
        (N - 1, 3) unit vectors. A zero-length segment takes the direction of the
        next segment of non-zero length, or of the previous one if none follows.
    """
    d = np.diff(points, axis=0)
    length = np.linalg.norm(d, axis=1)
    good = length > 0.0
    idx = np.flatnonzero(good)
    # For every segment, the first good segment at or after it (else the last good one).
    nxt = np.searchsorted(idx, np.arange(len(d)))
    nxt = idx[np.minimum(nxt, len(idx) - 1)]
    return d[nxt] / length[nxt, None]


class Polyline:
    """An (N, 3) polyline in mm.

    Args:
        points_mm: (N, 3) vertices [mm], finite, N >= 2, with at least two distinct
            points. Repeated points are kept (zero-length segments).

    Attributes:
        points: (N, 3) vertices [mm] (read-only).
        s_mm: (N,) arc length at each vertex [mm] (read-only), ``s_mm[0] = 0``.
        length_mm: total length [mm].
        tangents: (N - 1, 3) unit direction of each segment (read-only).

    Raises:
        DataError: if the points are not a finite (N, 3) array with two distinct points.
    """

    def __init__(self, points_mm: ArrayLike) -> None:
        p = as_points_mm(points_mm, "path points")
        seg = np.diff(p, axis=0)
        seg_len = np.linalg.norm(seg, axis=1)
        if not np.any(seg_len > 0.0):
            raise DataError("path points: all points are equal; a path needs two distinct points")
        self.points = p
        self.tangents = segment_tangents(p)
        self.s_mm = np.concatenate([[0.0], np.cumsum(seg_len)])
        self.length_mm = float(self.s_mm[-1])
        for a in (self.points, self.tangents, self.s_mm):
            a.flags.writeable = False
        self._seg = seg
        self._seg_len = seg_len
        self._tree: cKDTree | None = None

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])

    # -- arrays -----------------------------------------------------------------

    def closest(self, p: ArrayLike) -> Closest:
        """Closest points on the polyline.

        Args:
            p: (..., 3) positions [mm], finite.

        Returns:
            :class:`Closest` with leading shape ``(...)``.

        Raises:
            DataError: if p is not (..., 3) or not finite.
        """
        q = np.asarray(p, dtype=np.float64)
        if q.shape[-1:] != (3,):
            raise DataError(f"path query: expected positions of shape (..., 3), got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise DataError("path query: expected finite positions [mm], got NaN or inf")
        lead = q.shape[:-1]
        q = q.reshape(-1, 3)
        m, n = len(q), self.n_points
        if self._tree is None:
            self._tree = cKDTree(self.points)
        d_v, _ = self._tree.query(q)
        radius = d_v + 0.5 * self._seg_len.max()
        radius = radius * (1.0 + 1e-12) + 1e-12
        balls = self._tree.query_ball_point(q, radius, return_sorted=False)
        counts = np.fromiter(map(len, balls), dtype=np.intp, count=m)
        vid = np.fromiter(itertools.chain.from_iterable(balls), np.intp, int(counts.sum()))
        qid = np.repeat(np.arange(m), counts)
        # The segments on either side of each candidate vertex.
        seg = np.concatenate([vid - 1, vid])
        qid = np.concatenate([qid, qid])
        keep = (seg >= 0) & (seg <= n - 2)
        seg, qid = seg[keep], qid[keep]
        a = self.points[seg]
        d = self._seg[seg]
        dd = self._seg_len[seg] ** 2
        rel = q[qid] - a
        t = np.divide(np.einsum("ij,ij->i", rel, d), dd, out=np.zeros_like(dd), where=dd > 0.0)
        t = np.clip(t, 0.0, 1.0)
        foot = a + t[:, None] * d
        dist2 = np.einsum("ij,ij->i", q[qid] - foot, q[qid] - foot)
        # Per query, the candidate with the smallest distance (ties: lowest segment).
        order = np.lexsort((seg, dist2, qid))
        first = order[np.searchsorted(qid[order], np.arange(m))]
        j = seg[first]
        s = self.s_mm[j] + t[first] * self._seg_len[j]
        return Closest(
            point=foot[first].reshape(*lead, 3),
            distance_mm=np.sqrt(dist2[first]).reshape(lead),
            tangent=self.tangents[j].reshape(*lead, 3),
            s_mm=s.reshape(lead),
            fraction=(s / self.length_mm).reshape(lead),
            segment=j.reshape(lead),
        )

    def point_at(self, s_mm: ArrayLike) -> FloatArray:
        """Points at arc lengths ``s_mm`` (clipped to [0, length]). (...) -> (..., 3) [mm]."""
        s = np.clip(np.asarray(s_mm, dtype=np.float64), 0.0, self.length_mm)
        return np.stack([np.interp(s, self.s_mm, self.points[:, k]) for k in range(3)], axis=-1)
