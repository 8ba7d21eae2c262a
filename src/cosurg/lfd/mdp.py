"""The grid MDP of Sec. II-A, stored as a neighbour table.

States are the cells of a :class:`~cosurg.workspace.Grid`; actions are the 26
(or 6) neighbour moves; transitions are deterministic, a move off the edge stays
in place, and the target cell is terminal. The MDP is the table
``next_state[s, a]`` of shape (S, A): never an S x S or S x A x S array (at 22^3
states and 26 actions a dense S x A x S float64 array is about 23.6 GB).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosurg.errors import ConfigError
from cosurg.workspace import Grid

IntArray = NDArray[np.int64]


def neighbour_moves(connectivity: int) -> IntArray:
    """(A, 3) cell moves: 26 (faces, edges, corners) or 6 (faces)."""
    if connectivity == 26:
        moves = [m for m in itertools.product((-1, 0, 1), repeat=3) if any(m)]
    elif connectivity == 6:
        moves = [m for m in itertools.product((-1, 0, 1), repeat=3) if sum(map(abs, m)) == 1]
    else:
        raise ConfigError(f"connectivity: {connectivity}; expected 26 or 6")
    return np.asarray(moves, dtype=np.int64)


@dataclass(frozen=True, eq=False)
class GridMDP:
    """Deterministic grid MDP.

    Attributes:
        grid: the cell grid (task frame, mm).
        connectivity: 26 or 6.
        actions: (A, 3) cell moves.
        next_state: (S, A) successor of each state under each action.
    """

    grid: Grid = field(default_factory=Grid)
    connectivity: int = 26
    actions: IntArray = field(init=False)
    next_state: IntArray = field(init=False)

    def __post_init__(self) -> None:
        moves = neighbour_moves(self.connectivity)
        check_memory(self.grid, len(moves))
        n_s = self.grid.n_states
        ijk = self.grid.unravel(np.arange(n_s))  # (S, 3)
        shape = np.asarray(self.grid.shape)
        strides = np.array([shape[1] * shape[2], shape[2], 1])
        nxt = np.empty((n_s, len(moves)), dtype=np.int64)
        s_all = np.arange(n_s, dtype=np.int64)
        for a, m in enumerate(moves):  # one action at a time: no (S, A, 3) temporary
            dest = ijk + m
            inside = np.all((dest >= 0) & (dest < shape), axis=1)
            nxt[:, a] = np.where(inside, s_all + int(m @ strides), s_all)  # off the edge: stay
        moves.flags.writeable = False
        nxt.flags.writeable = False
        object.__setattr__(self, "actions", moves)
        object.__setattr__(self, "next_state", nxt)

    @property
    def n_states(self) -> int:
        return self.grid.n_states

    @property
    def n_actions(self) -> int:
        return len(self.actions)


# Bytes per state-action of an exact IRL run, counted from its allocations: the
# neighbour table (8), the count matrix and the visitation solver's P^T (2 x 12),
# their construction temporaries (3 x 8), Q, the soft policy and its exp (3 x 8),
# plus the reward net per state (16 hidden units x float32 x ~8 arrays) and the
# float64 vectors of soft VI.
BYTES_PER_STATE_ACTION = 80
BYTES_PER_STATE = 16 * 4 * 8 + 10 * 8


def available_memory_bytes() -> int | None:
    """MemAvailable of /proc/meminfo [bytes], or None where it cannot be read."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def estimated_bytes(grid: Grid, n_actions: int) -> int:
    """Peak memory of learning on ``grid`` with ``n_actions`` moves, estimated [bytes]."""
    return grid.n_states * (n_actions * BYTES_PER_STATE_ACTION + BYTES_PER_STATE)


def check_memory(grid: Grid, n_actions: int, available: int | None = None) -> None:
    """Raise before allocating if learning on ``grid`` would not fit in memory.

    Raises:
        ConfigError: the estimate exceeds the available memory; names the size.
    """
    need = estimated_bytes(grid, n_actions)
    avail = available_memory_bytes() if available is None else available
    if avail is not None and need > avail:
        nx, ny, nz = grid.shape
        raise ConfigError(
            f"grid {nx}x{ny}x{nz} ({grid.n_states:,} cells): learning needs about "
            f"{need / 1e9:,.1f} GB, {avail / 1e9:.1f} GB of memory available; use a coarser grid"
        )


def discretise(mdp: GridMDP, positions_mm: ArrayLike) -> IntArray:
    """Cell path of a demonstration: no skipped cells, no repeats, no loops.

    Consecutive samples whose cells are not neighbours are joined by the cells of
    a discrete line between them (each step a legal move); consecutive repeats
    are collapsed; a return to an earlier cell (tremor across a cell boundary)
    cuts the loop, so the path is simple and ends at the target cell. With 26
    neighbours, staircase corners are thinned (a cell is dropped when the cells
    before and after it are neighbours), giving the 26-connected digital curve:
    otherwise a diagonal move would skip a demonstrated cell for free and no
    policy could match the demonstration's cells.

    Args:
        positions_mm: (N, 3) positions in the task frame [mm].
    Returns:
        (T,) states; consecutive states are neighbours under ``mdp.connectivity``.
    """
    grid = mdp.grid
    cells = grid.cell_of(np.asarray(positions_mm, dtype=np.float64))
    keep = np.r_[True, np.any(np.diff(cells, axis=0) != 0, axis=1)]
    cells = cells[keep]
    c0 = cells[0]
    path: list[tuple[int, int, int]] = [(int(c0[0]), int(c0[1]), int(c0[2]))]
    for c in cells[1:]:
        cur = np.array(path[-1])
        while np.any(cur != c):
            d = c - cur
            if mdp.connectivity == 26:
                cur = cur + np.sign(d)
            else:  # 6-neighbour: move along the axis with the largest remaining gap
                ax = int(np.argmax(np.abs(d)))
                cur = cur.copy()
                cur[ax] += np.sign(d[ax])
            path.append((int(cur[0]), int(cur[1]), int(cur[2])))
    states = grid.ravel(np.asarray(path))
    # Cut loops: keep the path up to the first visit of each state, jump past returns.
    out: list[int] = []
    where: dict[int, int] = {}
    for s in states.tolist():
        if s in where:
            for dropped in out[where[s] + 1 :]:
                del where[dropped]
            del out[where[s] + 1 :]
        else:
            where[s] = len(out)
            out.append(s)
    # Thin corners: with 26 neighbours, a cell whose neighbours on the path are
    # neighbours of each other is a staircase step that any shortest path skips.
    if mdp.connectivity == 26:
        cells_out = grid.unravel(np.asarray(out, dtype=np.int64)).tolist()
        i = 1
        while i < len(cells_out) - 1:
            a, b = cells_out[i - 1], cells_out[i + 1]
            if max(abs(a[0] - b[0]), abs(a[1] - b[1]), abs(a[2] - b[2])) <= 1:
                del cells_out[i]
                i = max(i - 1, 1)
            else:
                i += 1
        return grid.ravel(np.asarray(cells_out, dtype=np.int64))
    return np.asarray(out, dtype=np.int64)


def greedy_rollout(
    next_state: IntArray, q: NDArray[np.floating], start: int, target: int, max_steps: int
) -> tuple[IntArray, bool]:
    """Follow argmax_a q(s, a) from ``start``.

    Stops at the target, on a revisited state (a greedy policy then loops
    forever), or after ``max_steps`` moves.

    Returns:
        (visited states including the start, reached the target).
    """
    s = int(start)
    path = [s]
    seen = {s}
    for _ in range(max_steps):
        if s == target:
            break
        s = int(next_state[s, int(np.argmax(q[s]))])
        if s in seen:
            break
        seen.add(s)
        path.append(s)
    return np.asarray(path, dtype=np.int64), s == target


def greedy_reaches(
    next_state: IntArray, q: NDArray[np.floating], starts: IntArray, target: int, max_steps: int
) -> NDArray[np.bool_]:
    """Whether the greedy policy reaches ``target`` from each start within ``max_steps``.

    Vectorised over starts: (B,) -> (B,) bool. A loop never reaches the target,
    so a fixed step limit is equivalent to loop detection for this question.
    """
    policy = np.argmax(q, axis=1)
    succ = next_state[np.arange(len(policy)), policy]
    s = np.asarray(starts, dtype=np.int64).copy()
    for _ in range(max_steps):
        s = np.where(s == target, s, succ[s])
    return s == target
