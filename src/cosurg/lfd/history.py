"""The per-update record of an IRL run: :class:`IRLHistory`.

One row per reward update (exact estimator) or per episode (sampled estimator),
with the greedy path evaluated after it. Stored on disk as ``history.csv`` (see
:meth:`IRLHistory.to_csv`) and in the study cache as the (n, 6) array of
:meth:`IRLHistory.to_array`, columns in the order of :data:`COLUMNS`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosurg.errors import DataError

# Column names of the CSV file and of to_array(), in order.
COLUMNS: tuple[str, ...] = ("episode", "return", "grad_norm", "elapsed_s", "demo_match", "reached")
_CSV_FORMAT = ["%d", "%d", "%.6g", "%.6f", "%.4f", "%d"]
_DTYPES: dict[str, Any] = {
    "episode": np.int64,
    "returns": np.float64,
    "grad_norm": np.float64,
    "elapsed_s": np.float64,
    "demo_match": np.float64,
    "reached": np.bool_,
}


@dataclass(frozen=True, eq=False)
class IRLHistory:
    """Learning history of one IRL run; every field has shape (n,).

    Attributes:
        episode: 1-based iteration (exact) or episode (sampled) number.
        returns: eq. (12) return of the greedy path after the update.
        grad_norm: norm of the reward-parameter gradient of the last update.
        elapsed_s: wall time since the start of the run [s].
        demo_match: fraction of the demonstration's cells the greedy path visits.
        reached: whether the greedy path reaches the target.
    """

    episode: NDArray[np.int64]
    returns: NDArray[np.float64]
    grad_norm: NDArray[np.float64]
    elapsed_s: NDArray[np.float64]
    demo_match: NDArray[np.float64]
    reached: NDArray[np.bool_]

    def __post_init__(self) -> None:
        n: int | None = None
        for f in fields(self):
            a = np.array(getattr(self, f.name), dtype=_DTYPES[f.name])
            if a.ndim != 1 or (n is not None and len(a) != n):
                want = "n" if n is None else str(n)
                raise DataError(f"IRLHistory.{f.name}: shape {a.shape}; expected ({want},)")
            n = len(a)
            a.flags.writeable = False
            object.__setattr__(self, f.name, a)

    def __len__(self) -> int:
        return len(self.episode)

    @classmethod
    def empty(cls) -> IRLHistory:
        return cls.from_array(np.zeros((0, len(COLUMNS))))

    def to_array(self) -> NDArray[np.float64]:
        """(n, 6) float64, columns :data:`COLUMNS` (``reached`` as 0/1)."""
        return np.column_stack(
            [np.asarray(getattr(self, f.name), dtype=np.float64) for f in fields(self)]
        ).reshape(len(self), len(COLUMNS))

    @classmethod
    def from_array(cls, a: ArrayLike, where: str = "history") -> IRLHistory:
        """Inverse of :meth:`to_array`.

        Raises:
            DataError: not an (n, 6) array of finite episode numbers.
        """
        arr = np.asarray(a, dtype=np.float64)
        if arr.ndim == 1 and arr.size == len(COLUMNS):  # one row, as loadtxt gives it
            arr = arr[None, :]
        if arr.ndim != 2 or arr.shape[1] != len(COLUMNS):
            raise DataError(f"{where}: shape {arr.shape}; expected (n, {len(COLUMNS)}) {COLUMNS}")
        if not np.all(np.isfinite(arr[:, [0, 5]])):
            raise DataError(f"{where}: non-finite episode or reached values")
        return cls(
            episode=arr[:, 0].astype(np.int64),
            returns=arr[:, 1],
            grad_norm=arr[:, 2],
            elapsed_s=arr[:, 3],
            demo_match=arr[:, 4],
            reached=arr[:, 5] > 0.5,
        )

    def to_csv(self, path: str | Path) -> Path:
        """Write ``history.csv`` with the header :data:`COLUMNS`."""
        np.savetxt(
            path,
            self.to_array(),
            delimiter=",",
            header=",".join(COLUMNS),
            comments="",
            fmt=_CSV_FORMAT,
        )
        return Path(path)

    @classmethod
    def from_csv(cls, path: str | Path) -> IRLHistory:
        """Read a file written by :meth:`to_csv`.

        Raises:
            DataError: the file is missing, has another header or bad rows.
        """
        p = Path(path)
        try:
            with p.open() as f:
                header = f.readline().strip()
            if header != ",".join(COLUMNS):
                raise DataError(f"{p}: header {header!r}; expected {','.join(COLUMNS)!r}")
            arr = np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2)
        except (OSError, ValueError) as exc:
            raise DataError(f"{p}: unreadable history ({exc})") from None
        if arr.size == 0:
            return cls.empty()
        return cls.from_array(arr, where=str(p))
