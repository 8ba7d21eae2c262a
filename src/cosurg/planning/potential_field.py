"""Potential-field local planner around the planned path (Sec. II-B, eq. 6-8).

    F     = F_att(p) + F_acc(p)                                               eq. (6)
    F_att = k_att1 (p_tar - p) + k_att2' sum_i (p_i - p) / |p_i - p|^3          eq. (7)
    F_acc = k_acc / |p_n - p|^2 * (p_{n+1} - p_n) / |p_{n+1} - p_n|,
            n = argmin_i |p_i - p|                                            eq. (8)

The robot moves along F by ``step_length_mm`` (0.25 mm) per control period; only
the direction of F matters, so F has no physical unit and only the ratios of the
gains do.

Singularities, and how each is guarded (so that F is finite for every input):

* p on (or within ~eps of) a path point: every ``|p_i - p|^2`` is softened to
  ``|p_i - p|^2 + eps^2`` with ``eps_mm = 1e-3`` (1 um, far below any position
  resolution of the task); the field differs from eq. (7)-(8) only within a few eps
  of a path point.
* repeated path points (zero-length segments): the direction at point n is that of
  the next segment of non-zero length after it.
* the nearest point being the last one (or a repeat of it): eq. (8) has no
  p_{n+1} there, so F_acc points at the target, ``unit(p_tar - p)``, with the same
  magnitude. Beyond the end of the path the tool then heads straight for the target
  and its progress along the path stays at the end. (Pushing on along the last
  segment would balance the pull back a few mm past the target, where the tool
  would stall; a zero F_acc lets it circle back onto the path before the end.)
* NaN in p: :meth:`PotentialField.force` returns zeros and :meth:`step` returns the
  target, the one point the field is built to lead to. +-inf and coordinates beyond
  ``FAR_MM = 1e9`` mm are clipped to +-1e9 mm first, so F stays finite.

Gains. The paper calls them handcrafted and gives none. Our defaults, and why:

* The path sum is normalised by the mean point spacing h: k_att2' = k_att2 * h, so
  the sum approximates the line integral ``k_att2 * int (c(s) - p)/|c(s) - p|^3 ds``
  and the field does not depend on how densely the path is sampled (twice the points
  would otherwise mean twice the pull). At distance r from a long straight stretch
  it pulls towards the path with about ``2 k_att2 / r``; near the end of the path the
  points all lie behind, and the pull has a backward part of up to ``k_att2 / r``.
* ``k_acc = 12``, with ``k_att2 = 1``: F_acc = k_acc / r^2 outweighs that backward
  pull out to r = k_acc / k_att2 = 12 mm, beyond the paper's 10 mm disturbances, so
  the field does not drag the tool backwards along the path (the paper's stated
  purpose for F_acc). Closer than lambda = k_acc / (2 k_att2) = 6 mm the tool moves
  mostly along the path and its offset decays like ``exp(-s / lambda)`` over the
  distance s travelled; further away it heads mostly back towards the path.
* ``k_att1 = 1e-3`` per mm: the target pull, k_att1 * D at distance D from the
  target. It must stay well below the path pull at the disturbance scale,
  2 k_att2 / (10 mm) = 0.2, for paths of ~100 mm (0.1 at D = 100 mm), or the tool
  cuts across curves straight for the target (with 1e-2, a 10 mm deviation on a
  helix of 100 mm slides back along the path by ~3 mm). It leads the tool home
  wherever the path terms fade.

Every gain is configurable; only their ratios matter, and they were chosen by the
criteria above, then checked on helix, spline and straight paths sampled at 0.25
to 1 mm (tests/planning/test_potential_field.py).

The shared-control tick runs the m steps of its horizon in one compiled kernel
(``cosurg.control._kernels.field_step``, tested against :meth:`PotentialField.step`
to 1e-9); this class is the reference form, vectorised over positions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosurg.errors import ConfigError
from cosurg.planning.polyline import Polyline, segment_tangents
from cosurg.validate import as_point_mm

FloatArray = NDArray[np.float64]

FAR_MM = 1e9
"""Coordinates are clipped to [-FAR_MM, FAR_MM] before the force is computed [mm]."""

_CHUNK = 1 << 18  # elements of the (M, N) temporaries in the array form


@dataclass(frozen=True)
class FieldConfig:
    """Gains and step of the potential field (eq. 6-8).

    Attributes:
        k_att1: gain of the pull towards the target [1/mm].
        k_att2: gain of the pull towards the path points, per mm of path (see the
            module docstring for the normalisation by the point spacing).
        k_acc: gain of the push along the path at the nearest point [mm].
        step_length_mm: distance moved along F per control period [mm].
        eps_mm: softening length of every ``|p_i - p|`` [mm].

    Raises:
        ConfigError: for non-finite or negative gains, a non-positive step or eps.
    """

    k_att1: float = 1e-3
    k_att2: float = 1.0
    k_acc: float = 12.0
    step_length_mm: float = 0.25
    eps_mm: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("k_att1", "k_att2", "k_acc"):
            v = getattr(self, name)
            if not (_is_real(v) and math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"field {name}: expected a finite gain >= 0, got {v!r}")
        for name in ("step_length_mm", "eps_mm"):
            v = getattr(self, name)
            if not (_is_real(v) and math.isfinite(v) and v > 0.0):
                raise ConfigError(f"field {name}: expected a finite value > 0, got {v!r}")


def _is_real(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


class PotentialField:
    """The field of eq. (6)-(8) around one planned path.

    Args:
        path_points: (N, 3) planned path [mm] (see :class:`~cosurg.planning.Polyline`).
        target: (3,) target [mm]; the last path point if omitted.
        config: gains and step; ``FieldConfig()`` if omitted.

    Raises:
        DataError: for invalid path points or a target that is not a finite (3,) position.
    """

    def __init__(
        self,
        path_points: ArrayLike,
        target: ArrayLike | None = None,
        config: FieldConfig | None = None,
    ) -> None:
        self.config = cfg = config if config is not None else FieldConfig()
        self.path = Polyline(path_points)
        pts = self.path.points
        n = len(pts)
        tar = pts[-1].copy() if target is None else as_point_mm(target, "potential field target")
        self.target = tar
        self.target.flags.writeable = False
        self.k_att1 = float(cfg.k_att1)
        self.k_att2 = float(cfg.k_att2)
        self.k_acc = float(cfg.k_acc)
        self.step_length_mm = float(cfg.step_length_mm)
        self.eps_mm = float(cfg.eps_mm)
        self.spacing_mm = self.path.length_mm / (n - 1)
        self._k2 = self.k_att2 * self.spacing_mm  # k_att2' of eq. (7)
        # Direction of eq. (8) at each point: zero at the last point and its repeats.
        dirs = np.zeros((n, 3))
        dirs[:-1] = segment_tangents(pts)
        last = np.all(pts == pts[-1], axis=1)
        self.tail = n - int(np.argmin(last[::-1]))
        """First index of the last point's repeats: from it on, F_acc points at the target."""
        dirs[self.tail :] = 0.0  # replaced by the direction to the target
        self.directions = dirs
        self.directions.flags.writeable = False

    # -- arrays (reference form) ------------------------------------------------

    def force(self, p: ArrayLike) -> FloatArray:
        """F of eq. (6) at positions p.

        Args:
            p: (..., 3) positions [mm]; NaN rows give zero force.

        Returns:
            (..., 3) force, finite everywhere.
        """
        q = np.asarray(p, dtype=np.float64)
        if q.shape[-1:] != (3,):
            raise ConfigError(
                f"potential field: expected positions of shape (..., 3), got {q.shape}"
            )
        lead = q.shape[:-1]
        q = q.reshape(-1, 3)
        bad = np.any(np.isnan(q), axis=1)
        q = np.clip(np.where(np.isnan(q), 0.0, q), -FAR_MM, FAR_MM)
        pts, n = self.path.points, self.path.n_points
        out = np.empty_like(q)
        step = max(1, _CHUNK // n)
        for i in range(0, len(q), step):  # chunks bound the (M, N, 3) temporaries
            qq = q[i : i + step]
            d = pts[None, :, :] - qq[:, None, :]  # p_i - p
            r2 = np.einsum("mnk,mnk->mn", d, d) + self.eps_mm**2
            f = self.k_att1 * (self.target - qq)  # eq. (7), first term
            f += self._k2 * np.einsum("mn,mnk->mk", r2**-1.5, d)  # eq. (7), path sum
            nearest = np.argmin(r2, axis=1)
            acc = self.k_acc / r2[np.arange(len(qq)), nearest]  # eq. (8)
            dirs = self.directions[nearest]
            at_end = nearest >= self.tail
            to_tar = self.target - qq[at_end]
            norm = np.linalg.norm(to_tar, axis=1, keepdims=True)
            dirs[at_end] = np.divide(to_tar, norm, out=np.zeros_like(to_tar), where=norm > 0.0)
            f += acc[:, None] * dirs
            out[i : i + step] = f
        out[bad] = 0.0
        return out.reshape(*lead, 3)

    def step(self, p: ArrayLike) -> FloatArray:
        """Next position: ``step_length_mm`` along F, or the target if it is closer.

        Args:
            p: (..., 3) positions [mm].

        Returns:
            (..., 3) next positions [mm]; the target for NaN rows; p itself where F = 0.
        """
        q = np.asarray(p, dtype=np.float64)
        f = self.force(q)
        q = np.clip(q, -FAR_MM, FAR_MM)
        norm = np.linalg.norm(f, axis=-1, keepdims=True)
        unit = np.divide(f, norm, out=np.zeros_like(f), where=norm > 0.0)
        nxt = q + self.step_length_mm * unit
        to_tar = np.linalg.norm(self.target - q, axis=-1, keepdims=True)
        nxt = np.where(to_tar <= self.step_length_mm, self.target, nxt)
        return np.where(np.any(np.isnan(q), axis=-1, keepdims=True), self.target, nxt)
