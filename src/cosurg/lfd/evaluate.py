"""Evaluation of a learned policy (Sec. V-A): eq. (12) return, demonstration match,
success rate from a start box, and the convergence episode."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosurg.errors import DataError
from cosurg.lfd.mdp import GridMDP, greedy_reaches

if TYPE_CHECKING:
    from cosurg.lfd.irl import IRLResult

OK_DEMO_MATCH = 0.9
"""Below this demo match, learning has failed (a warning, ``"ok": false``)."""
OK_REPRO_MAX_MM = 1.0
"""Where the planned path lies further than this from the demonstration [mm], learning
has failed (the largest distance, so a path that is right on average but cuts one
corner by several millimetres is flagged too; the targets are 0.3 mean, 0.8 max)."""

# Half-size of the start box of Sec. V-A: x, y over 10 mm and z over 17.5 mm [mm].
PAPER_START_BOX_HALF_MM = (5.0, 5.0, 8.75)


def paper_return(path_states: ArrayLike, demo_states: ArrayLike) -> int:
    """Eq. (12): +1 for each state of the learned path that is in the demonstration, else -1."""
    path = np.asarray(path_states)
    on = np.isin(path, np.asarray(demo_states))
    return int(on.sum() - (~on).sum())


def demo_match(path_states: ArrayLike, demo_states: ArrayLike) -> float:
    """Fraction of the demonstration's cells that the learned path visits."""
    demo = np.unique(np.asarray(demo_states))
    return float(np.isin(demo, np.asarray(path_states)).mean())


def start_states(
    mdp: GridMDP,
    start_mm: ArrayLike,
    n: int = 200,
    box_half_mm: tuple[float, float, float] = PAPER_START_BOX_HALF_MM,
    seed: int = 0,
) -> NDArray[np.int64]:
    """States of ``n`` positions drawn uniformly (seeded) in a box around ``start_mm``,
    clipped to the workspace."""
    rng = np.random.default_rng(seed)
    half = np.asarray(box_half_mm, dtype=np.float64)
    p = np.asarray(start_mm, dtype=np.float64) + rng.uniform(-half, half, size=(n, 3))
    return mdp.grid.state_of(mdp.grid.workspace.clip(p))


def success_rate(
    mdp: GridMDP, q: NDArray[np.floating], starts: NDArray[np.int64], target: int, max_steps: int
) -> float:
    """Fraction of ``starts`` from which the greedy policy reaches ``target`` in ``max_steps``."""
    return float(greedy_reaches(mdp.next_state, q, starts, target, max_steps).mean())


def convergence_episode(returns: ArrayLike, rel_tol: float = 0.05) -> int:
    """First episode (1-based) after which the return stays within ``rel_tol`` of its final value.

    The band is ``rel_tol * max(|final|, 1)`` so that a final return near 0 still
    has a band of at least ``rel_tol``.
    """
    r = np.asarray(returns, dtype=np.float64)
    if r.size == 0:
        return 0
    band = rel_tol * max(abs(r[-1]), 1.0)
    outside = np.flatnonzero(np.abs(r - r[-1]) > band)
    return int(outside[-1] + 2) if outside.size else 1


@dataclass(frozen=True)
class IRLSummary:
    """The evaluation of Sec. V-A of one IRL run.

    Attributes:
        algo: ``deep`` or ``linear``.
        estimator: ``exact`` or ``sampled``.
        success_rate: fraction of the seeded starts in the paper's start box from
            which the greedy policy reaches the target.
        reached_target: whether the greedy path from the demonstration's start does.
        demo_match: fraction of the demonstration's cells that greedy path visits.
        paper_return: eq. (12) return of that path.
        convergence_episode: see :func:`convergence_episode`.
        wall_s: wall time of the run [s].
        updates: rows of the history (iterations or episodes).
        demo_cells: cells of the discretised demonstration (of the longest one).
        reward_scale: beta the run used.
        repro_mean_mm, repro_max_mm: mean and max distance from the smoothed planned
            path to the demonstration [mm] (:func:`reproduction_error`); None until
            a planner fills them in (the planner lives above this layer).
    """

    algo: str
    estimator: str
    success_rate: float
    reached_target: bool
    demo_match: float
    paper_return: int
    convergence_episode: int
    wall_s: float
    updates: int
    demo_cells: int
    reward_scale: float = 5.0
    repro_mean_mm: float | None = None
    repro_max_mm: float | None = None

    @property
    def ok(self) -> bool:
        """Learning worked: the greedy path reaches the target, matches at least
        :data:`OK_DEMO_MATCH` of the demonstration, and (if measured) the planned path
        lies within :data:`OK_REPRO_MAX_MM` of it everywhere."""
        return not self.problems()

    def problems(self) -> list[str]:
        """Why :attr:`ok` is False, one phrase per failed criterion (empty if ok)."""
        out = []
        if not self.reached_target:
            out.append("the greedy path does not reach the target")
        if self.demo_match < OK_DEMO_MATCH:
            out.append(f"demo_match {self.demo_match:.2f} < {OK_DEMO_MATCH}")
        if self.repro_max_mm is not None and not self.repro_max_mm <= OK_REPRO_MAX_MM:
            out.append(
                f"reproduction error {self.repro_max_mm:.2f} mm > {OK_REPRO_MAX_MM} mm (max; "
                f"mean {self.repro_mean_mm:.2f} mm)"
            )
        return out

    def with_reproduction(self, mean_mm: float, max_mm: float) -> IRLSummary:
        """A copy with the planned path's reproduction error filled in."""
        return replace(self, repro_mean_mm=float(mean_mm), repro_max_mm=float(max_mm))

    def to_dict(self) -> dict[str, Any]:
        """The JSON entry of ``summary.json`` (keyed by algo there, so no ``algo`` key)."""
        return {
            "success_rate": self.success_rate,
            "reached_target": self.reached_target,
            "demo_match": self.demo_match,
            "return": self.paper_return,
            "convergence_episode": self.convergence_episode,
            "estimator": self.estimator,
            "wall_s": self.wall_s,
            "updates": self.updates,
            "demo_cells": self.demo_cells,
            "reward_scale": self.reward_scale,
            "repro_mean_mm": self.repro_mean_mm,
            "repro_max_mm": self.repro_max_mm,
            "ok": self.ok,
        }

    @classmethod
    def from_dict(cls, algo: str, d: Mapping[str, Any]) -> IRLSummary:
        """Inverse of :meth:`to_dict`.

        Raises:
            DataError: a key is missing.
        """
        try:
            return cls(
                algo=algo,
                estimator=str(d["estimator"]),
                success_rate=float(d["success_rate"]),
                reached_target=bool(d["reached_target"]),
                demo_match=float(d["demo_match"]),
                paper_return=int(d["return"]),
                convergence_episode=int(d["convergence_episode"]),
                wall_s=float(d["wall_s"]),
                updates=int(d["updates"]),
                demo_cells=int(d["demo_cells"]),
                reward_scale=float(d.get("reward_scale", 5.0)),
                repro_mean_mm=None if d.get("repro_mean_mm") is None else float(d["repro_mean_mm"]),
                repro_max_mm=None if d.get("repro_max_mm") is None else float(d["repro_max_mm"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(f"IRL summary of {algo!r}: bad or missing {exc}") from None


def evaluate_policy(
    mdp: GridMDP,
    result: IRLResult,
    demo_states: NDArray[np.int64],
    start_mm: ArrayLike,
    n_starts: int = 200,
    max_steps: int = 200,
    seed: int = 0,
) -> IRLSummary:
    """The evaluation of Sec. V-A of one IRL run.

    Args:
        mdp: the grid MDP the run used.
        result: the run (its Q-table, greedy path and history are evaluated).
        demo_states: (T,) the demonstration's cell path; the last is the target.
        start_mm: (3,) centre of the start box of the success rate [mm].
        n_starts: seeded starts of the success rate.
        max_steps: step limit of the greedy rollouts [moves].
        seed: seeds the start states.
    """
    target = int(demo_states[-1])
    starts = start_states(mdp, start_mm, n_starts, seed=seed)
    path = result.path
    return IRLSummary(
        reward_scale=result.reward_scale,
        algo=result.algo,
        estimator=result.estimator,
        success_rate=success_rate(mdp, result.q, starts, target, max_steps),
        reached_target=bool(path[-1] == target),
        demo_match=demo_match(path, demo_states),
        paper_return=paper_return(path, demo_states),
        convergence_episode=convergence_episode(result.history.returns),
        wall_s=float(result.wall_s),
        updates=len(result.history),
        demo_cells=len(demo_states),
    )


def distance_to_polyline(points_mm: ArrayLike, polyline_mm: ArrayLike) -> NDArray[np.float64]:
    """Distance of each point to the nearest point of a polyline [mm].

    Args:
        points_mm: (M, 3) points [mm].
        polyline_mm: (N, 3) vertices of the polyline [mm], N >= 1.
    Returns:
        (M,) distances [mm].
    """
    p = np.asarray(points_mm, dtype=np.float64)
    v = np.asarray(polyline_mm, dtype=np.float64)
    if len(v) == 1:
        return np.linalg.norm(p - v[0], axis=1)
    a, ab = v[:-1], np.diff(v, axis=0)  # (N-1, 3)
    ab2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    out = np.empty(len(p))
    for i in range(0, len(p), 256):  # blocks of 256 points keep the (B, N, 3) temporaries small
        q = p[i : i + 256, None, :]
        t = np.clip(np.einsum("bnj,nj->bn", q - a, ab) / ab2, 0.0, 1.0)
        d = q - (a + t[..., None] * ab)
        out[i : i + 256] = np.sqrt(np.einsum("bnj,bnj->bn", d, d).min(axis=1))
    return out


def reproduction_error(path_mm: ArrayLike, demo_mm: ArrayLike) -> tuple[float, float]:
    """Mean and max distance from a planned path to the demonstration [mm].

    Args:
        path_mm: (M, 3) smoothed planned path [mm].
        demo_mm: (N, 3) demonstration positions [mm].
    Returns:
        (mean, max) of :func:`distance_to_polyline` over the path's points [mm].
    """
    d = distance_to_polyline(path_mm, demo_mm)
    return float(d.mean()), float(d.max())
