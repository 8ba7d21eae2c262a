"""The one validator of positions where they enter the library (task frame, mm).

Every public function that takes points calls :func:`as_points_mm` or
:func:`as_point_mm`, so the same bad input gives the same :class:`DataError`
wherever it enters.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosurg.errors import DataError

FloatArray = NDArray[np.float64]


def as_points_mm(
    points: ArrayLike, name: str, *, min_points: int = 2, distinct: bool = False
) -> FloatArray:
    """A finite (N, 3) float64 copy of ``points`` [mm], read-only.

    Args:
        points: (N, 3) positions [mm].
        name: what the points are, for the error message (e.g. ``"trial reference_mm"``).
        min_points: smallest N accepted.
        distinct: also require two distinct points (a path with a length).

    Raises:
        DataError: naming ``name``, the shape, or the first non-finite row.
    """
    try:
        a = np.array(points, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise DataError(f"{name}: expected an (N, 3) array of positions [mm] ({err})") from None
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < min_points:
        raise DataError(
            f"{name}: expected an (N, 3) array of positions [mm] with N >= {min_points}, "
            f"got shape {a.shape}"
        )
    if not np.isfinite(a).all():
        i = int(np.argmax(~np.isfinite(a).all(axis=1)))
        raise DataError(f"{name}: row {i} is not finite: {a[i].tolist()}")
    if distinct and not np.any(a[1:] != a[:1]):
        raise DataError(f"{name}: all points are equal; a path needs two distinct points")
    a.flags.writeable = False
    return a


def as_point_mm(point: ArrayLike, name: str) -> FloatArray:
    """A finite (3,) float64 copy of ``point`` [mm], read-only.

    Raises:
        DataError: naming ``name`` and the value.
    """
    try:
        a = np.array(point, dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(f"{name}: expected a finite (3,) position [mm], got {point!r}") from None
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise DataError(f"{name}: expected a finite (3,) position [mm], got {point!r}")
    a.flags.writeable = False
    return a
