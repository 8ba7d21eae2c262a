"""A learned policy on disk: the directory that ``cosurg learn`` writes per algorithm.

Files: ``reward.npy`` (the learned reward g, shape ``grid.shape``), ``q.npy``
(S, A), ``history.csv``, ``learned_path.csv``, ``policy.json`` (grid,
connectivity, start and target states) and ``demonstrations.npz`` (the
demonstrations learnt from, arrays ``d0``, ``d1``, ...; the planner fits the
path to them where the policy follows them). ``cosurg plan --policy DIR`` reads it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cosurg.errors import DataError
from cosurg.lfd.history import IRLHistory
from cosurg.lfd.mdp import GridMDP
from cosurg.workspace import Grid, Workspace

FORMAT = "cosurg.policy/1"


@dataclass(frozen=True, eq=False)
class LearnedPolicy:
    """Reward and Q-table of one IRL run, with the grid they live on."""

    grid: Grid
    connectivity: int
    reward: NDArray[np.floating]  # (S,)
    q: NDArray[np.floating]  # (S, A)
    start_state: int
    target_state: int
    algo: str
    estimator: str
    demos_mm: tuple[NDArray[np.float64], ...] = ()  # (N_i, 3) each [mm]

    def mdp(self) -> GridMDP:
        return GridMDP(self.grid, self.connectivity)

    def save(self, directory: str | Path, history: IRLHistory | None = None) -> Path:
        """Write the policy directory (and ``history.csv`` if given); returns it."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        np.save(d / "reward.npy", np.asarray(self.reward).reshape(self.grid.shape))
        np.save(d / "q.npy", np.asarray(self.q))
        if history is not None:
            history.to_csv(d / "history.csv")
        if self.demos_mm:
            arrays: dict[str, Any] = {f"d{i}": p for i, p in enumerate(self.demos_mm)}
            np.savez(d / "demonstrations.npz", **arrays)
        meta = {
            "format": FORMAT,
            "algo": self.algo,
            "estimator": self.estimator,
            "connectivity": self.connectivity,
            "grid_shape": list(self.grid.shape),
            "workspace_lo_mm": list(self.grid.workspace.lo),
            "workspace_hi_mm": list(self.grid.workspace.hi),
            "start_state": self.start_state,
            "target_state": self.target_state,
        }
        (d / "policy.json").write_text(json.dumps(meta, indent=2) + "\n")
        return d

    @classmethod
    def load(cls, directory: str | Path) -> LearnedPolicy:
        """Read a policy directory; a directory holding ``deep``/``linear`` takes ``deep``.

        Raises:
            DataError: a file is missing or inconsistent.
        """
        d = Path(directory)
        if not (d / "policy.json").is_file():
            for algo in ("deep", "linear"):
                if (d / algo / "policy.json").is_file():
                    d = d / algo
                    break
            else:
                raise DataError(
                    f"{directory}: no policy.json here or in deep/ or linear/; "
                    "expected the output directory of 'cosurg learn'"
                )
        try:
            meta = json.loads((d / "policy.json").read_text())
            if meta.get("format") != FORMAT:
                raise DataError(
                    f"{d / 'policy.json'}: format {meta.get('format')!r}; expected {FORMAT!r}"
                )
            grid = Grid(
                Workspace(tuple(meta["workspace_lo_mm"]), tuple(meta["workspace_hi_mm"])),
                tuple(meta["grid_shape"]),
            )
            reward = np.load(d / "reward.npy").ravel()
            q = np.load(d / "q.npy")
            demos: tuple[NDArray[np.float64], ...] = ()
            if (d / "demonstrations.npz").is_file():
                with np.load(d / "demonstrations.npz", allow_pickle=False) as z:
                    keys = sorted(z.files, key=lambda k: int(k[1:]))
                    demos = tuple(np.asarray(z[k], dtype=np.float64) for k in keys)
        except (OSError, ValueError, KeyError) as exc:
            raise DataError(f"{d}: unreadable policy ({exc})") from None
        pol = cls(
            grid,
            int(meta["connectivity"]),
            reward,
            q,
            int(meta["start_state"]),
            int(meta["target_state"]),
            str(meta["algo"]),
            str(meta["estimator"]),
            demos,
        )
        n_a = len(pol.mdp().actions)
        if reward.shape != (grid.n_states,) or q.shape != (grid.n_states, n_a):
            raise DataError(
                f"{d}: reward {reward.shape} / q {q.shape} do not match the grid "
                f"({grid.n_states} states, {n_a} actions)"
            )
        if not np.all(np.isfinite(q)):
            raise DataError(f"{d / 'q.npy'}: contains non-finite values")
        for i, p in enumerate(demos):
            if p.ndim != 2 or p.shape[1] != 3 or len(p) < 2 or not np.all(np.isfinite(p)):
                raise DataError(
                    f"{d / 'demonstrations.npz'}: d{i} has shape {p.shape}; "
                    "expected (N, 3) finite positions, N >= 2"
                )
        return pol
