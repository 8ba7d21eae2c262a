"""The real-time loop of a live trial: absolute deadlines, one task tick per period.

Per period k (deadline ``t0 + k * period_s`` on the monotonic clock, so the loop
never drifts: a late tick does not push the later deadlines back):

1. wait for the deadline (sleep until shortly before it, then spin; the spin keeps
   the period error near the clock's resolution instead of the scheduler's);
2. read the device: ``hand = device.read(t_k, task.tool_mm)`` (a
   :class:`~cosurg.operators.live.LiveInput` maps the handle through
   :class:`~cosurg.task.mapping.Teleoperation`: motion scale, clutch);
3. ``task.tick(hand, hold=held)`` (:class:`~cosurg.task.TrajectoryFollowTask`): the
   shared controller's step, ``robot.servo_cp``, the robot's step; with ``held``
   (device silent for 30 ms, a bad sample, clutch open) the tool holds;
4. record: the task's own pre-allocated buffers hold the tick; the loop stores the
   period error in a pre-allocated array and publishes the tool state to the viewer
   through a :class:`LiveSlot` (a seqlock over a fixed float buffer: the loop never
   waits for the viewer, and allocates nothing for it).

The **period error** of tick k is the time it started minus its deadline [s]; a
**missed deadline** is a tick whose deadline had already passed when the loop came
to wait for it (the previous tick overran its period). Late ticks run back to back
until the loop is on time again. Nothing is written to disk during a trial: the
session commits the record once, at its end (:mod:`cosurg.live.session`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cosurg.errors import ConfigError

FloatArray = NDArray[np.float64]

__all__ = [
    "LiveSlot",
    "LiveTrialResult",
    "Pacer",
    "PeriodStats",
    "period_stats",
    "run_live_trial",
]

SPIN_S = 3e-4
"""The last part of each wait is spent spinning on the clock [s] (sleep overshoots ~0.1 ms)."""


@dataclass(frozen=True)
class PeriodStats:
    """Timing of one trial's loop.

    Attributes:
        rate_hz: the loop's rate [Hz].
        n_ticks: ticks run.
        p50_s, p99_s, max_s: median, 99th percentile and largest period error [s].
        missed: ticks whose deadline had passed before the loop waited for them.
    """

    rate_hz: float
    n_ticks: int
    p50_s: float
    p99_s: float
    max_s: float
    missed: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (NaN for an empty trial becomes 0.0)."""
        out: dict[str, Any] = {}
        for k, v in self.__dict__.items():
            out[k] = 0.0 if isinstance(v, float) and not math.isfinite(v) else v
        return out


def period_stats(errors_s: FloatArray, missed: int, rate_hz: float) -> PeriodStats:
    """Period statistics from the (T,) period errors [s] of a trial."""
    e = np.asarray(errors_s, dtype=np.float64)
    if e.size == 0:
        return PeriodStats(float(rate_hz), 0, math.nan, math.nan, math.nan, int(missed))
    p50, p99 = np.percentile(e, [50.0, 99.0])
    return PeriodStats(
        float(rate_hz), int(e.size), float(p50), float(p99), float(e.max()), int(missed)
    )


class Pacer:
    """Paces a loop on absolute deadlines ``t0 + k * period_s`` of a monotonic clock.

    Args:
        period_s: the period [s].
        clock: monotonic clock [s] (``time.perf_counter``: CLOCK_MONOTONIC on Linux).
        sleep: sleep function [s].
        spin_s: how long before a deadline sleeping stops and spinning starts [s].
    """

    def __init__(
        self,
        period_s: float,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
        spin_s: float = SPIN_S,
    ) -> None:
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ConfigError(f"loop period_s: expected a finite period > 0 s, got {period_s!r}")
        self.period_s = float(period_s)
        self._clock = clock
        self._sleep = sleep
        self._spin = float(spin_s)
        self.t0 = math.nan
        self.k = 0
        self.missed = 0

    def start(self) -> None:
        """Tick 0's deadline is now."""
        self.t0 = self._clock()
        self.k = 0
        self.missed = 0

    def wait(self) -> float:
        """Wait for the next deadline; return the period error (start - deadline) [s]."""
        clock = self._clock
        deadline = self.t0 + self.k * self.period_s
        self.k += 1
        now = clock()
        if now > deadline:
            if self.k > 1:
                self.missed += 1
            return now - deadline
        rest = deadline - now - self._spin
        if rest > 0.0:
            self._sleep(rest)
        now = clock()
        while now < deadline:
            now = clock()
        return now - deadline


class LiveSlot:
    """Latest-value hand-off from the loop to the viewer (one writer, any readers).

    A seqlock over a fixed float buffer: the writer bumps the sequence to odd, writes,
    bumps it to even; a reader copies the buffer and retries if the sequence moved or
    was odd. The writer never blocks and allocates nothing.

    With ``shared=True`` the buffer and the sequence live in shared memory
    (``multiprocessing.RawArray``), and the slot can be handed to a spawned process (the
    page's, :class:`~cosurg.live.viewer_process.ViewerProcess`) as a Process argument.
    Across processes the seqlock relies on stores becoming visible in program order
    (x86-TSO); on a weakly ordered CPU a reader may rarely see one mixed frame (only
    drawn, never used for control).

    Buffer layout (see the ``I_*`` indices): tick, time [s], tool (3) [mm], hand (3)
    [mm], alpha, rule, held, q (6), predicted (m, 3) [mm].
    """

    I_TICK, I_T, I_TOOL, I_HAND, I_ALPHA, I_RULE, I_HELD, I_Q, I_PRED = 0, 1, 2, 5, 8, 9, 10, 11, 17

    def __init__(self, horizon: int, *, shared: bool = False, _raw: Any = None) -> None:
        self.horizon = int(horizon)
        n = self.I_PRED + 3 * self.horizon
        fresh = _raw is None  # else: a view, rebuilt in another process, of a shared slot
        if shared and fresh:
            import multiprocessing.sharedctypes as sc

            _raw = (sc.RawArray("d", n), sc.RawArray("q", 1))  # zero-filled
        self._raw = _raw
        if _raw is None:
            self.buf = np.zeros(n)
            self._seq = np.zeros(1, dtype=np.int64)
        else:
            self.buf = np.frombuffer(_raw[0], dtype=np.float64)
            self._seq = np.frombuffer(_raw[1], dtype=np.int64)
        if fresh:
            self.buf[self.I_RULE] = -1.0

    def __reduce__(self) -> tuple[Any, ...]:
        if self._raw is None:
            raise TypeError("LiveSlot: only a shared=True slot can go to another process")
        return (partial(LiveSlot, _raw=self._raw), (self.horizon,))

    @property
    def seq(self) -> int:
        """The sequence number (odd while a write is in progress)."""
        return int(self._seq[0])

    def write(
        self,
        k: int,
        t: float,
        tool: FloatArray,
        hand: FloatArray,
        alpha: float,
        rule: int,
        held: bool,
        q: FloatArray,
        predicted: FloatArray,
    ) -> None:
        """Publish one tick (called by the loop)."""
        b, seq = self.buf, self._seq
        seq[0] += 1
        b[0] = k
        b[1] = t
        b[2:5] = tool
        b[5:8] = hand
        b[8] = alpha
        b[9] = rule
        b[10] = held
        b[11:17] = q
        b[17:].reshape(-1, 3)[:] = predicted
        seq[0] += 1

    def read(self, out: FloatArray | None = None, tries: int = 100) -> FloatArray | None:
        """A consistent copy of the buffer, or None if none could be had in ``tries``."""
        out = np.empty_like(self.buf) if out is None else out
        for _ in range(tries):
            s0 = int(self._seq[0])
            if s0 & 1:
                time.sleep(0)
                continue
            out[:] = self.buf
            if int(self._seq[0]) == s0:
                return out
        return None


@dataclass(frozen=True, eq=False)
class LiveTrialResult:
    """What a live trial produced.

    Attributes:
        record: the task's :class:`~cosurg.task.TrialRecord` (incl. ``held``).
        stats: the loop's :class:`PeriodStats`.
        period_errors_s: (T,) period error of every tick [s].
        aborted: the trial was stopped (e-stop) before its end.
        abort_reason: why (``"page"``, ``"device"``, ``"ctrl-c"``), or ``""``.
        scheduler: the OS scheduling policy the loop ran under (``"fifo"``: real-time).
    """

    record: Any
    stats: PeriodStats
    period_errors_s: FloatArray
    aborted: bool
    abort_reason: str
    scheduler: str = "other"


def _never() -> str:
    return ""


def run_live_trial(
    task: Any,
    device: Any,
    *,
    should_stop: Callable[[], str] | None = None,
    slot: LiveSlot | None = None,
    pacer: Pacer | None = None,
) -> LiveTrialResult:
    """Run one reset task to its end in real time, one tick per period.

    Args:
        task: a :class:`~cosurg.task.TrajectoryFollowTask`, already ``reset``.
        device: an :class:`~cosurg.operators.InputDevice`, already ``reset``; if it has
            a ``status`` (a live device), ``status.held`` holds the tool and
            ``status.estop`` aborts the trial.
        should_stop: called once per tick; a non-empty string (the reason: page
            e-stop, Ctrl-C) aborts the trial before the tick.
        slot: where each tick is published for the viewer.
        pacer: the deadlines; a new :class:`Pacer` at the task's period if omitted.

    Returns:
        The record, the loop's statistics, and whether the trial was aborted.
    """
    period = float(task.config.period_s)
    pacer = pacer if pacer is not None else Pacer(period)
    n_max = int(task.config.n_ticks_max)
    errors = np.zeros(n_max)
    read, tick, tool = device.read, task.tick, task.tool_mm
    has_status = hasattr(device, "status")
    ctrl = task.controller
    robot = task.robot
    # A networked arm (crtk-*) holds by itself when its measured_cp goes stale; the
    # controller then holds too, so its command does not run away from the arm.
    robot_holds = hasattr(robot, "holding")
    check = should_stop if should_stop is not None else _never
    aborted, reason = False, ""
    k = 0
    pacer.start()
    while True:
        err = pacer.wait()
        why = check()
        if why:
            aborted, reason = True, why
            break
        t = k * period
        hand = read(t, tool)
        held = False
        if has_status:
            st = device.status
            if st.estop:
                aborted, reason = True, "device"
                break
            held = bool(st.held)
        if robot_holds and robot.holding:
            held = True
        errors[k] = err
        done = tick(hand, hold=held)
        k += 1
        if slot is not None:
            slot.write(
                k,
                t,
                tool,
                hand,
                ctrl.alpha,
                ctrl.rule_index,
                held,
                robot.measured_js(),
                ctrl.predicted_positions,
            )
        if done:
            break
    errs = errors[:k].copy()
    stats = period_stats(errs, pacer.missed, 1.0 / period)
    return LiveTrialResult(task.record(), stats, errs, aborted, reason)
