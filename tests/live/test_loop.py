"""The real-time loop: absolute deadlines, period statistics, the viewer hand-off, holds."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from cosurg.live.loop import LiveSlot, Pacer, period_stats, run_live_trial
from cosurg.task.config import TaskConfig
from cosurg.task.trajectory_follow import TrajectoryFollowTask


class FakeClock:
    """A clock that advances only when slept on or when told (work inside a tick)."""

    def __init__(self) -> None:
        self.now = 100.0
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        self.now += 1e-7  # reading the clock takes a little time
        return self.now

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.now += s


def test_pacer_keeps_absolute_deadlines_and_counts_missed():
    clock = FakeClock()
    pacer = Pacer(0.01, clock=clock, sleep=clock.sleep, spin_s=0.0)
    pacer.start()
    t0 = pacer.t0
    starts = []
    work = [0.002, 0.002, 0.025, 0.002, 0.002, 0.002, 0.002]  # tick 2 overruns 2.5 periods
    for w in work:
        pacer.wait()
        starts.append(clock.now)
        clock.now += w
    starts = np.array(starts)
    deadlines = t0 + 0.01 * np.arange(len(work))
    # Each tick starts at (or just after) its own deadline, or late but never rescheduled.
    assert np.all(starts >= deadlines - 1e-12)
    # Tick 2 ended at t0 + 0.045: deadlines 3 and 4 had passed -> 2 missed, run back to back.
    assert pacer.missed == 2
    assert starts[3] == pytest.approx(t0 + 0.045, abs=1e-6)
    assert starts[5] == pytest.approx(deadlines[5], abs=1e-6)  # on time again: no drift
    assert starts[6] == pytest.approx(deadlines[6], abs=1e-6)


def test_period_stats_match_numpy():
    rng = np.random.default_rng(1)
    e = rng.exponential(1e-4, size=1001)
    s = period_stats(e, 3, 100.0)
    assert s.p50_s == pytest.approx(float(np.median(e)))
    assert s.p99_s == pytest.approx(float(np.sort(e)[990]))  # linear: index 0.99 * 1000
    assert s.max_s == float(e.max()) and s.missed == 3 and s.n_ticks == 1001
    assert period_stats(np.zeros(0), 0, 100.0).to_dict()["p99_s"] == 0.0


def test_slot_reader_never_sees_a_torn_write():
    slot = LiveSlot(horizon=10)
    stop = threading.Event()
    bad = []

    def writer() -> None:
        k = 0
        while not stop.is_set():
            k += 1
            v = np.full(3, float(k))
            slot.write(k, k * 0.01, v, v, 0.5, 1, False, np.full(6, float(k)),
                       np.full((10, 3), float(k)))  # fmt: skip

    th = threading.Thread(target=writer)
    th.start()
    out = np.zeros_like(slot.buf)
    try:
        for _ in range(2000):
            b = slot.read(out)
            if b is None:
                continue
            k = b[LiveSlot.I_TICK]
            if not (np.all(b[LiveSlot.I_TOOL : LiveSlot.I_TOOL + 3] == k)
                    and np.all(b[LiveSlot.I_PRED :] == k)):  # fmt: skip
                bad.append(k)
    finally:
        stop.set()
        th.join()
    assert not bad


def _task(mode: str = "none") -> TrajectoryFollowTask:
    ref = np.linspace([20.0, 50.0, 35.0], [80.0, 50.0, 35.0], 61)
    return TrajectoryFollowTask(ref, ref, mode, False, TaskConfig(period_s=0.005, time_limit_s=1.0))


class Status:
    def __init__(self) -> None:
        self.held = False
        self.estop = False


class ScriptedLive:
    """A live-like device (has ``status``): a straight hand line, held in ticks 20..39,
    e-stop at tick 60."""

    def __init__(self, start: np.ndarray) -> None:
        self.status = Status()
        self.k = 0
        self.start = start

    def read(self, t_s: float, tool_mm: np.ndarray) -> np.ndarray:
        k = self.k
        self.k += 1
        self.status.held = 20 <= k < 40
        self.status.estop = k >= 60
        return self.start + np.array([0.1 * k, 0.0, 0.0])


def test_held_ticks_hold_the_tool_and_estop_aborts():
    task = _task()
    dev = ScriptedLive(task.start_mm.copy())
    task.reset(0, task.start_mm)
    slot = LiveSlot(task.config.shared.horizon)
    res = run_live_trial(task, dev, slot=slot)
    rec = res.record
    assert res.aborted and res.abort_reason == "device"
    assert rec.n_ticks == 60 and res.stats.n_ticks == 60
    np.testing.assert_array_equal(rec.held, (np.arange(60) >= 20) & (np.arange(60) < 40))
    held = np.flatnonzero(rec.held)
    # While held the measured tool does not move.
    m = rec.measured
    assert np.abs(m[held] - m[held[0] - 1]).max() < 1e-9
    # Before and after, the tool moves with the hand (mode none).
    assert m[19, 0] > m[0, 0] + 1.0 and m[59, 0] > m[40, 0] + 1.0
    assert slot.buf[LiveSlot.I_TICK] == 60


def test_page_stop_aborts_before_the_next_tick():
    task = _task()
    task.reset(0, task.start_mm)
    n = {"k": 0}

    class Dev:
        def read(self, t_s: float, tool_mm: np.ndarray) -> np.ndarray:
            n["k"] += 1
            return task.start_mm.copy()

    res = run_live_trial(task, Dev(), should_stop=lambda: "page" if n["k"] >= 10 else "")
    assert res.aborted and res.abort_reason == "page" and res.record.n_ticks == 10
