"""Fixtures shared by the test modules."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

Helix = Callable[..., np.ndarray]


def _helix(n: int | None = None, *, spacing_mm: float | None = None) -> np.ndarray:
    """The test helix: 1.5 turns' worth of radius 20 mm, 8 mm rise per radian, in the box.

    Args:
        n: number of points (evenly spaced in angle, so in arc length).
        spacing_mm: instead of ``n``, the point spacing [mm] (0.25 mm if neither is given).

    Returns:
        (n, 3) positions [mm], about 101 mm long.
    """
    if n is None:
        arc_per_rad = math.hypot(20.0, 8.0)
        n = int(round(1.5 * math.pi * arc_per_rad / (spacing_mm or 0.25))) + 1
    th = np.linspace(0.0, 1.5 * np.pi, n)
    return np.c_[20 * np.cos(th) + 50, 20 * np.sin(th) + 50, 8 * th + 10]


@pytest.fixture(scope="session")
def helix() -> Helix:
    """The test helix builder: ``helix(n)`` or ``helix(spacing_mm=...)``, (n, 3) [mm]."""
    return _helix
