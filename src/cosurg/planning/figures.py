"""A figure like the paper's Fig. 2: the planned path and its potential field.

Panel (a) shows the raw (cell-centre) path and the smoothed path in 3-D.
Panel (b) shows a slice of the potential field (eq. 6-8) through the plane that
best fits the smoothed path, drawn as arrows. It also shows example
realignment trajectories, obtained by iterating ``PotentialField.step`` from
starts set off the path in that plane.

Matplotlib is imported inside the function. The figure is a bare
``matplotlib.figure.Figure`` (no pyplot), so no global state is left behind.
Saving it uses the Agg canvas.
"""

from __future__ import annotations

from os import PathLike
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosurg.errors import ConfigError
from cosurg.validate import as_points_mm

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from cosurg.planning.potential_field import PotentialField

FloatArray = NDArray[np.float64]


def _plane_of(points: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Centroid (3,) and in-plane axes (2, 3) of the plane fitting the points best."""
    centroid = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centroid, full_matrices=False)
    return centroid, vt[:2]


def realignment_trajectories(
    field: PotentialField, starts_mm: ArrayLike, max_steps: int
) -> FloatArray:
    """Iterate ``field.step`` from several starts at once, until all reach the target.

    Args:
        field: the potential field (positions in mm).
        starts_mm: (T, 3) start positions [mm].
        max_steps: largest number of steps.

    Returns:
        (K + 1, T, 3) positions [mm] after 0..K steps, K <= max_steps. A trajectory
        that reached ``field.target`` stays there (the field's step snaps to it).
    """
    p = np.asarray(starts_mm, dtype=np.float64).reshape(-1, 3)
    out = [p]
    for _ in range(max_steps):
        if np.all(p == field.target):
            break
        p = np.asarray(field.step(p), dtype=np.float64)
        out.append(p)
    return np.stack(out)


def plot_planned_path(
    raw_mm: ArrayLike,
    smooth_mm: ArrayLike,
    field: PotentialField | None = None,
    *,
    offset_mm: float = 8.0,
    n_trajectories: int = 4,
    n_arrows: int = 21,
    margin_mm: float = 10.0,
    out_path: str | PathLike[str] | None = None,
) -> Figure:
    """Draw the planned path and a slice of its potential field (Fig. 2).

    Args:
        raw_mm: (K, 3) raw cell-centre path [mm].
        smooth_mm: (M, 3) smoothed path [mm].
        field: the potential field to draw; default ``PotentialField(smooth_mm)``.
        offset_mm: distance of the realignment starts from the path [mm], in the
            slice plane, alternating sides.
        n_trajectories: number of realignment trajectories, started beside the
            path at the fractions (j + 0.5) / n_trajectories of its length.
        n_arrows: arrows along the longer side of the slice (square spacing).
        margin_mm: margin of the slice around the path [mm].
        out_path: if given, the figure is also saved there (format from the suffix).

    Returns:
        The figure, with panels (a) and (b).
    """
    from matplotlib.figure import Figure

    from cosurg.planning.potential_field import PotentialField

    raw = as_points_mm(raw_mm, "raw_mm")
    smooth = as_points_mm(smooth_mm, "smooth_mm")
    if n_trajectories < 0 or n_arrows < 2:
        raise ConfigError(
            f"figure: need n_trajectories >= 0 and n_arrows >= 2, got {n_trajectories}, {n_arrows}"
        )
    if field is None:
        field = PotentialField(smooth)

    fig = Figure(figsize=(13.0, 5.5))
    gs = fig.add_gridspec(1, 2, width_ratios=(1.0, 1.15), left=0.01, right=0.98, wspace=0.12)
    ax3 = fig.add_subplot(gs[0], projection="3d")
    ax3.plot(*raw.T, "o-", color="0.35", ms=3.5, lw=0.9, label="raw (cell centres)")
    ax3.plot(*smooth.T, "-", color="C0", lw=2.0, label="smoothed (convolution + cubic spline)")
    ax3.scatter(*smooth[0], color="C2", s=40, label="start", depthshade=False)
    ax3.scatter(*smooth[-1], color="C3", marker="*", s=120, label="target", depthshade=False)
    ax3.set_xlabel("x [mm]")
    ax3.set_ylabel("y [mm]")
    ax3.set_zlabel("z [mm]")
    ax3.set_box_aspect(tuple(np.ptp(np.vstack([raw, smooth]), axis=0) + 1e-6))
    ax3.set_title("(a) trajectories after smoothing and interpolation", pad=12)
    ax3.legend(loc="upper center", bbox_to_anchor=(0.5, 0.02), ncol=2, fontsize=8)

    centroid, axes = _plane_of(smooth)
    uv_path = (smooth - centroid) @ axes.T
    lo, hi = uv_path.min(axis=0) - margin_mm, uv_path.max(axis=0) + margin_mm
    # Square arrow spacing: n_arrows along the longer side of the slice.
    h = float(np.max(hi - lo)) / (n_arrows - 1)
    n_u, n_v = (np.ceil((hi - lo) / h).astype(int) + 1).tolist()
    u, v = np.meshgrid(lo[0] + h * np.arange(n_u), lo[1] + h * np.arange(n_v))
    pts = centroid + u.reshape(-1, 1) * axes[0] + v.reshape(-1, 1) * axes[1]
    f_uv = np.asarray(field.force(pts), dtype=np.float64) @ axes.T
    norm = np.linalg.norm(f_uv, axis=1, keepdims=True)
    f_uv = np.divide(f_uv, norm, out=np.zeros_like(f_uv), where=norm > 0)

    ax2 = fig.add_subplot(gs[1])
    ax2.quiver(
        u, v, f_uv[:, 0].reshape(u.shape), f_uv[:, 1].reshape(u.shape),
        color="0.6", angles="xy", pivot="mid", width=0.003,
        label="field direction F / |F| (in-plane part)",
    )  # fmt: skip
    ax2.plot(*uv_path.T, "-", color="C0", lw=2.0, label="smoothed path")
    ax2.plot(*uv_path[-1], "*", color="C3", ms=12, label="target")

    s = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(smooth, axis=0), axis=1))))
    starts = np.empty((n_trajectories, 3))
    for j in range(n_trajectories):
        i = int(np.searchsorted(s, s[-1] * (j + 0.5) / n_trajectories))
        i = min(max(i, 1), len(smooth) - 1)
        t_uv = axes @ (smooth[i] - smooth[i - 1])  # path direction, in the plane
        n_uv = np.array([-t_uv[1], t_uv[0]]) / max(float(np.linalg.norm(t_uv)), 1e-12)
        starts[j] = smooth[i] + (-1.0) ** j * offset_mm * (n_uv @ axes)
    max_steps = int(np.ceil(3.0 * (s[-1] + offset_mm) / field.step_length_mm))
    trajs_uv = (realignment_trajectories(field, starts, max_steps) - centroid) @ axes.T
    for j in range(n_trajectories):
        ax2.plot(*trajs_uv[:, j].T, "--", color="C1", lw=1.2,
                 label="realignment trajectories" if j == 0 else None)  # fmt: skip
        ax2.plot(*trajs_uv[0, j], "o", color="C1", ms=5)
    ax2.set_aspect("equal")
    ax2.set_xlim(lo[0] - h, u.max() + h)
    ax2.set_ylim(lo[1] - h, v.max() + h)
    ax2.set_xlabel("u [mm] (first principal axis of the path)")
    ax2.set_ylabel("v [mm] (second principal axis)")
    ax2.set_title("(b) potential field slice and example realignment trajectories")
    ax2.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2, fontsize=8)
    if out_path is not None:
        fig.savefig(out_path, dpi=150)
    return fig
