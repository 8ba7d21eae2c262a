"""The page's transform gizmo as a 3-D handle (``--device browser``), for demos without hardware.

The viewer calls :meth:`BrowserSource.push` from its viser callbacks with the gizmo's
position [mm] each time it moves, and :meth:`BrowserSource.set_connected` when a browser
client connects or leaves. viser throttles gizmo events to about 10-20 Hz, so
:meth:`BrowserSource.latest` *interpolates* between the last two events: it plays the
event stream back delayed by one event interval ``dt`` (the time between the last two
events, clamped to [``min_interval_s``, ``max_interval_s``] = [5, 100] ms), reaching each
event's position ``dt`` after it arrived. This adds one event interval of latency (50-100 ms
at viser's rate) and never overshoots, where extrapolation would (chosen for a demo where
smoothness matters more than latency; the figures are printed by ``tests/operators``'s
interpolation test and measured in ``benchmarks/bench_udp.py``).

**Frame.** The viewer pushes the gizmo's position in the *task* frame [mm] (the scene's
frame); :attr:`BrowserSource.default_teleop` has motion scale 1, so with the gizmo placed
on the tool at the start of a trial, the hand goes exactly where the gizmo is dragged
(re-anchored after a dropout).

**Freshness.** The gizmo sends nothing while the user does not drag it, so event gaps are
no dropout: while a client is connected, every sample is fresh (``t_recv_s`` = now; the
hand at rest is where the gizmo rests). Disconnection (``set_connected(False)``) freezes
the stream: the newest sample keeps its time stamp and ages into a dropout after 30 ms.
The gizmo has no clutch (``has_clutch = False``): after a dropout
:class:`~cosurg.operators.live.LiveInput` re-anchors on the first fresh sample. The
page's Start and e-stop buttons may be fed through :meth:`press_start` and
:meth:`press_estop` (each appears in exactly one sample).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from cosurg.operators.live import MAX_COORD_MM, RawSample
from cosurg.task.mapping import TeleopConfig


class BrowserSource:
    """Gizmo events -> an interpolated handle stream (see the module docstring).

    Args:
        min_interval_s: shortest interpolation interval [s].
        max_interval_s: longest interpolation interval [s] (after an idle gap the gizmo's
            first new event is reached within this).
        clock: the clock of ``push`` times and ``t_recv_s`` (``time.monotonic``).
        name: label.
    """

    has_clutch = False
    default_teleop = TeleopConfig(motion_scale=1.0)
    """The gizmo lives in the page's task frame [mm]: it moves the hand 1:1 (no scaling)."""

    def __init__(
        self,
        *,
        min_interval_s: float = 0.005,
        max_interval_s: float = 0.1,
        clock: Callable[[], float] = time.monotonic,
        name: str = "browser",
    ) -> None:
        self.name = name
        self.min_interval_s = float(min_interval_s)
        self.max_interval_s = float(max_interval_s)
        self._clock = clock
        self._lock = threading.Lock()
        self._connected = False
        self._t0 = self._t1 = -math.inf
        self._p0 = (0.0, 0.0, 0.0)
        self._p1 = (0.0, 0.0, 0.0)
        self._n_events = 0
        self._start = False
        self._estop = False
        self._last: RawSample | None = None
        self._counts = {"received": 0, "accepted": 0, "non_finite": 0, "out_of_range": 0}

    def open(self) -> None:
        """Nothing to start: the viewer feeds :meth:`push` (idempotent)."""

    def set_connected(self, connected: bool) -> None:
        """A browser client is connected (True) or gone (False: the stream stops)."""
        with self._lock:
            self._connected = bool(connected)

    @property
    def connected(self) -> bool:
        return self._connected

    def push(self, position_mm: ArrayLike, t_s: float | None = None) -> bool:
        """A gizmo event: position (3,) [mm, device frame] at source-clock time ``t_s``.

        Thread-safe. A non-finite or out-of-range position is counted and ignored.

        Returns:
            True if accepted.
        """
        p = np.asarray(position_mm, dtype=np.float64).reshape(3)
        x, y, z = float(p[0]), float(p[1]), float(p[2])
        t = self._clock() if t_s is None else float(t_s)
        with self._lock:
            self._counts["received"] += 1
            if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
                self._counts["non_finite"] += 1
                return False
            if max(abs(x), abs(y), abs(z)) > MAX_COORD_MM:
                self._counts["out_of_range"] += 1
                return False
            self._counts["accepted"] += 1
            if self._n_events == 0:
                self._p0, self._t0 = (x, y, z), t
            else:
                # start the new segment where the playback is now, so the hand never jumps
                self._p0, self._t0 = self._position_at(t), self._t1
            self._p1, self._t1 = (x, y, z), t
            self._n_events += 1
            return True

    def press_start(self) -> None:
        """The page's Start button: the next sample has ``start`` set."""
        self._start = True

    def press_estop(self) -> None:
        """The page's e-stop button: the next sample has ``estop`` set."""
        self._estop = True

    def _position_at(self, t: float) -> tuple[float, float, float]:
        dt = min(max(self._t1 - self._t0, self.min_interval_s), self.max_interval_s)
        a = min(max((t - self._t1) / dt, 0.0), 1.0)
        p0, p1 = self._p0, self._p1
        return (
            p0[0] + a * (p1[0] - p0[0]),
            p0[1] + a * (p1[1] - p0[1]),
            p0[2] + a * (p1[2] - p0[2]),
        )

    def latest(self) -> RawSample | None:
        """The interpolated gizmo position now while connected; frozen once disconnected."""
        with self._lock:
            if self._n_events == 0:
                return None
            if not self._connected:
                if self._last is None:
                    p = np.array(self._p1)
                    p.flags.writeable = False
                    self._last = RawSample(
                        p, math.nan, self._t1, True, False, False, self._n_events - 1
                    )
                return self._last
            now = self._clock()
            p = np.array(self._position_at(now))
            p.flags.writeable = False
            start, estop = self._start, self._estop
            self._start = self._estop = False
            self._last = RawSample(p, math.nan, now, True, start, estop, self._n_events - 1)
            return self._last

    def counters(self) -> dict[str, int]:
        """received (pushes), accepted, non_finite, out_of_range."""
        with self._lock:
            return dict(self._counts)

    def close(self) -> None:
        """Disconnect (idempotent)."""
        self.set_connected(False)
