"""Rate control for joystick-like devices (SpaceMouse, gamepad): deflection -> velocity -> position.

A rate-control device reports a deflection in [-1, 1] per axis, not a position. Each
poll, :func:`rate_step` turns it into a velocity with a dead band and integrates it into a
virtual handle position [mm, device frame]; :class:`RateControlSource` runs that in a poll
thread and publishes the handle as :class:`~cosurg.operators.live.RawSample`\\ s, so the
rest of the chain (:class:`~cosurg.operators.live.LiveInput`: motion scale, clutch,
dropout) is the same as for a position device.

Velocity per axis, with deflection ``d`` clipped to [-1, 1] (NaN reads as 0), dead band
``b`` and top speed ``v_max``::

    v = 0                                              if |d| <= b
    v = sign(d) * v_max * (|d| - b) / (1 - b)          otherwise

so the speed rises continuously from 0 at the edge of the dead band to ``v_max`` at full
deflection. The step ``dt`` is clipped to [0, ``max_dt_s``] (a stalled poll does not
fling the handle), and the position to +-10 000 mm.

Defaults: ``v_max`` = 100 mm/s at the handle, i.e. 20 mm/s of hand in the task frame at the
motion scale 0.2 (the simulated participants move at 12-22 mm/s); dead band 0.1.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Protocol

import numpy as np

from cosurg.errors import ConfigError, DeviceError
from cosurg.operators.live import MAX_COORD_MM, RawSample

DEFAULT_MAX_SPEED_MM_S = 100.0
DEFAULT_DEAD_BAND = 0.1
DEFAULT_MAX_DT_S = 0.05


def rate_velocity(d: float, max_speed_mm_s: float, dead_band: float) -> float:
    """Velocity [mm/s] for one axis' deflection ``d`` (see the module docstring)."""
    if not math.isfinite(d):
        return 0.0
    d = min(max(d, -1.0), 1.0)
    m = abs(d)
    if m <= dead_band:
        return 0.0
    return math.copysign(max_speed_mm_s * (m - dead_band) / (1.0 - dead_band), d)


def rate_step(
    position_mm: tuple[float, float, float],
    deflection: tuple[float, float, float],
    dt_s: float,
    max_speed_mm_s: float = DEFAULT_MAX_SPEED_MM_S,
    dead_band: float = DEFAULT_DEAD_BAND,
    max_dt_s: float = DEFAULT_MAX_DT_S,
) -> tuple[float, float, float]:
    """One integration step: the handle position after ``dt_s`` of ``deflection``.

    Args:
        position_mm: (x, y, z) handle position [mm, device frame].
        deflection: (dx, dy, dz) in [-1, 1] (clipped; NaN reads as 0).
        dt_s: time step [s], clipped to [0, max_dt_s].
        max_speed_mm_s: speed at full deflection [mm/s].
        dead_band: deflections up to this magnitude give no motion, in [0, 1).
        max_dt_s: longest step integrated [s].

    Returns:
        (x, y, z) new position [mm], clipped to +-MAX_COORD_MM.
    """
    dt = min(max(dt_s, 0.0), max_dt_s) if math.isfinite(dt_s) else 0.0
    out = []
    for p, d in zip(position_mm, deflection, strict=True):
        q = p + rate_velocity(d, max_speed_mm_s, dead_band) * dt
        out.append(min(max(q, -MAX_COORD_MM), MAX_COORD_MM))
    return (out[0], out[1], out[2])


class DeviceReader(Protocol):
    """What a rate-control source polls (the hardware part; faked in tests)."""

    def poll(self) -> tuple[tuple[float, float, float], bool, bool, bool]:
        """((dx, dy, dz) deflection in [-1, 1], engaged, start, estop). Raises on failure."""
        ...

    def close(self) -> None: ...


class RateControlSource:
    """Polls a :class:`DeviceReader` at ``poll_hz`` in a thread and integrates it.

    The reader is made *inside* the poll thread by ``reader_factory`` (pygame and HID
    handles must stay in the thread that opened them); :meth:`open` waits for it and
    re-raises its :class:`DeviceError`. If a poll fails, the thread counts a
    ``read_errors``, keeps the message in :attr:`error` and stops: the stream ages into a
    dropout.

    Args:
        reader_factory: makes the reader (raises DeviceError if the device is absent).
        has_clutch: the device has a dead-man/clutch button (sets ``engaged``).
        poll_hz: polling rate [Hz].
        max_speed_mm_s, dead_band, max_dt_s: see :func:`rate_step`.
        clock: the clock of ``t_recv_s`` (``time.monotonic``).
        name: label.
    """

    def __init__(
        self,
        reader_factory: Callable[[], DeviceReader],
        *,
        has_clutch: bool,
        poll_hz: float = 250.0,
        max_speed_mm_s: float = DEFAULT_MAX_SPEED_MM_S,
        dead_band: float = DEFAULT_DEAD_BAND,
        max_dt_s: float = DEFAULT_MAX_DT_S,
        clock: Callable[[], float] = time.monotonic,
        name: str = "rate-control",
    ) -> None:
        for what, v, ok in (
            ("poll_hz", poll_hz, poll_hz > 0.0),
            ("max_speed_mm_s", max_speed_mm_s, max_speed_mm_s > 0.0),
            ("dead_band", dead_band, 0.0 <= dead_band < 1.0),
            ("max_dt_s", max_dt_s, max_dt_s > 0.0),
        ):
            if not (math.isfinite(v) and ok):
                raise ConfigError(f"{name} {what}: invalid value {v}")
        self.name = name
        self.has_clutch = bool(has_clutch)
        self.poll_hz = float(poll_hz)
        self.max_speed_mm_s = float(max_speed_mm_s)
        self.dead_band = float(dead_band)
        self.max_dt_s = float(max_dt_s)
        self._factory = reader_factory
        self._clock = clock
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._open_error: DeviceError | None = None
        self.error: str | None = None
        self._sample: RawSample | None = None
        self._counts = {"received": 0, "accepted": 0, "read_errors": 0}

    def open(self) -> None:
        """Start polling (idempotent). Raises DeviceError if the device is absent."""
        if self._thread is not None:
            return
        self._stop.clear()
        self._ready.clear()
        self._open_error = None
        t = threading.Thread(target=self._run, name=f"cosurg-{self.name}", daemon=True)
        t.start()
        self._ready.wait(timeout=10.0)
        if self._open_error is not None:
            t.join(timeout=2.0)
            raise self._open_error
        self._thread = t

    def latest(self) -> RawSample | None:
        return self._sample

    def counters(self) -> dict[str, int]:
        """received = accepted = polls published; read_errors (informational)."""
        return dict(self._counts)

    def close(self) -> None:
        t, self._thread = self._thread, None
        if t is not None:
            self._stop.set()
            t.join(timeout=2.0)

    def _run(self) -> None:
        try:
            reader = self._factory()
        except DeviceError as exc:
            self._open_error = exc
            self._ready.set()
            return
        except Exception as exc:  # a driver failing in an unforeseen way is "device absent"
            self._open_error = DeviceError(f"{self.name}: cannot open the device ({exc})")
            self._ready.set()
            return
        self._ready.set()
        period = 1.0 / self.poll_hz
        last = self._sample  # a re-opened source continues where its handle was
        pos = (0.0, 0.0, 0.0) if last is None else tuple(last.position_mm.tolist())
        t_prev = self._clock()
        seq = 0 if last is None else last.seq + 1
        try:
            deadline = t_prev
            while not self._stop.is_set():
                try:
                    defl, engaged, start, estop = reader.poll()
                except Exception as exc:
                    self._counts["read_errors"] += 1
                    self.error = f"{self.name}: device read failed ({exc})"
                    return
                now = self._clock()
                pos = rate_step(
                    pos, defl, now - t_prev, self.max_speed_mm_s, self.dead_band, self.max_dt_s
                )
                t_prev = now
                p = np.array(pos)
                p.flags.writeable = False
                self._sample = RawSample(
                    p, math.nan, now, bool(engaged), bool(start), bool(estop), seq
                )
                seq += 1
                self._counts["received"] += 1
                self._counts["accepted"] += 1
                deadline += period
                wait = deadline - self._clock()
                if wait > 0.0:
                    self._stop.wait(wait)
                else:
                    deadline = self._clock()
        finally:
            reader.close()
