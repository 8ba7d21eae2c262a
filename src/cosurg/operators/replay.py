"""Replay a recorded hand trajectory as a live device (``--device replay:FILE``).

The file is a ``t,x,y,z`` CSV (header line, then one sample per row: time [s], handle
position in the *device* frame [mm]), validated when the source is made: a
:class:`~cosurg.errors.DataError` names the file, the row and the field of the first problem
(non-numeric, non-finite, time not strictly increasing, |coordinate| > 10 000 mm, fewer
than two rows), in the form :mod:`cosurg.demos` uses. There is no workspace check: the
positions are in the device frame, before the motion scale.

From :meth:`ReplaySource.open` on, the file plays in real time: at clock time ``t`` the
sample is the file's trajectory at ``t_file = t_0 + (t - t_open)``, linearly interpolated
between the two rows around it (so any row spacing streams as a continuous hand; rows at
10 ms give the recorded samples themselves within 10 ms), stamped ``t_recv_s = t``. The
clutch is engaged throughout and no button is pressed. When the file ends the stream
stops: the last row stays the newest sample, with its own time stamp, so it ages into a
dropout, and :attr:`ReplaySource.finished` becomes True. A replay has no clutch
(``has_clutch = False``): after a dropout, :class:`~cosurg.operators.live.LiveInput`
re-anchors on the first fresh sample.
"""

from __future__ import annotations

import csv
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from cosurg.errors import DataError
from cosurg.operators.live import MAX_COORD_MM, RawSample

FIELDS = ("t", "x", "y", "z")


def load_replay(path: str | Path) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Read and validate a ``t,x,y,z`` CSV: (N,) times [s] and (N, 3) positions [mm].

    Raises:
        DataError: naming the file, row and field of the first problem.
    """
    path = Path(path)
    if path.is_dir():
        raise DataError(f"{path}: is a directory; expected a t,x,y,z CSV file")
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            rows = [r for r in csv.reader(fh)]
    except FileNotFoundError:
        raise DataError(f"{path}: no such replay file") from None
    except UnicodeDecodeError as exc:
        raise DataError(
            f"{path}: not a UTF-8 text CSV (undecodable byte at offset {exc.start})"
        ) from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read ({exc.strerror})") from None
    numbered = [(i + 1, r) for i, r in enumerate(rows) if any(c.strip() for c in r)]
    if not numbered:
        raise DataError(f"{path}: empty file; expected a header 't,x,y,z' and at least 2 rows")
    header = [c.strip() for c in numbered[0][1]]
    if header != list(FIELDS):
        raise DataError(
            f"{path}: row {numbered[0][0]} (header): columns {header}; expected 't,x,y,z'"
        )
    body = numbered[1:]
    if len(body) < 2:
        raise DataError(f"{path}: {len(body)} sample row(s); expected at least 2")
    values = np.empty((len(body), 4))
    for i, (line, row) in enumerate(body):
        if len(row) != 4:
            raise DataError(f"{path}: row {line}: {len(row)} fields; expected 4 (t,x,y,z)")
        for j, cell in enumerate(row):
            try:
                v = float(cell)
            except ValueError:
                raise DataError(
                    f"{path}: row {line}, field {FIELDS[j]!r}: {cell!r} is not a number"
                ) from None
            if not math.isfinite(v):
                raise DataError(f"{path}: row {line}, field {FIELDS[j]!r}: value {v} is not finite")
            if j > 0 and abs(v) > MAX_COORD_MM:
                raise DataError(
                    f"{path}: row {line}, field {FIELDS[j]!r}: {v} mm is beyond "
                    f"+-{MAX_COORD_MM:.0f} mm"
                )
            values[i, j] = v
        if i > 0 and values[i, 0] <= values[i - 1, 0]:
            raise DataError(
                f"{path}: row {line}, field 't': time {values[i, 0]} does not "
                f"increase (previous {values[i - 1, 0]}); expected strictly "
                "increasing time"
            )
    return values[:, 0].copy(), values[:, 1:].copy()


class ReplaySource:
    """A ``t,x,y,z`` CSV streamed in real time from :meth:`open` (see the module docstring).

    Args:
        file: the CSV file.
        clock: the stream's clock (``time.monotonic``).
        name: label (``replay:FILE``).

    Raises:
        DataError: the file is missing or malformed.
    """

    has_clutch = False

    def __init__(
        self,
        file: str | Path,
        *,
        clock: Callable[[], float] = time.monotonic,
        name: str | None = None,
    ) -> None:
        self.file = Path(file)
        self.name = name if name is not None else f"replay:{file}"
        self._t, self._p = load_replay(self.file)
        self._tl = self._t.tolist()
        self._pl = self._p.tolist()
        self._clock = clock
        self._t_open: float | None = None
        self._k = 0  # segment index of the last latest()
        self._lock = threading.Lock()
        self._served = 0
        self._last: RawSample | None = None

    @property
    def duration_s(self) -> float:
        """Time from the first row to the last [s]."""
        return self._tl[-1] - self._tl[0]

    @property
    def finished(self) -> bool:
        """True once the whole file has played."""
        return self._t_open is not None and self._clock() - self._t_open >= self.duration_s

    def open(self) -> None:
        """Start playing (idempotent: a second call does not restart)."""
        if self._t_open is None:
            self._t_open = self._clock()
            self._k = 0

    def latest(self) -> RawSample | None:
        """The trajectory now (interpolated), or the last row once finished; None if not open."""
        t_open = self._t_open
        if t_open is None:
            return None
        with self._lock:
            now = self._clock()
            tl, pl = self._tl, self._pl
            tf = tl[0] + (now - t_open)
            n = len(tl)
            if tf >= tl[-1]:
                if self._last is None or self._last.seq != n - 1:
                    self._last = self._sample(pl[-1], t_open + tl[-1] - tl[0], n - 1)
                return self._last
            k = self._k
            while k + 1 < n - 1 and tl[k + 1] <= tf:
                k += 1
            self._k = k
            a = (tf - tl[k]) / (tl[k + 1] - tl[k])
            p0, p1 = pl[k], pl[k + 1]
            pos = (
                p0[0] + a * (p1[0] - p0[0]),
                p0[1] + a * (p1[1] - p0[1]),
                p0[2] + a * (p1[2] - p0[2]),
            )
            self._last = self._sample(pos, now, k)
            return self._last

    def _sample(self, pos: object, t_recv: float, k: int) -> RawSample:
        p = np.array(pos, dtype=np.float64)
        p.flags.writeable = False
        self._served += 1
        return RawSample(p, self._tl[k], t_recv, True, False, False, k)

    def counters(self) -> dict[str, int]:
        """``received`` = ``accepted`` = samples served (a validated file has no rejections)."""
        return {"received": self._served, "accepted": self._served}

    def close(self) -> None:
        """Nothing to release (idempotent)."""
