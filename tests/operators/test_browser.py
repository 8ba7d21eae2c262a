"""BrowserSource: interpolation between gizmo events (exact, with a hand-set clock),
idle-but-connected is not a dropout, disconnection is."""

from __future__ import annotations

import math
import threading

import numpy as np

from cosurg.operators.browser import BrowserSource
from cosurg.operators.live import LiveInput


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def at(src, clock, t):
    clock.t = t
    return src.latest()


def test_interpolates_between_the_last_two_events_one_interval_late():
    clock = Clock()
    src = BrowserSource(clock=clock)
    src.set_connected(True)
    assert src.latest() is None
    src.push([0.0, 0.0, 0.0], 0.0)
    assert at(src, clock, 0.01).position_mm.tolist() == [0.0, 0.0, 0.0]
    src.push([10.0, 0.0, 0.0], 0.05)
    np.testing.assert_allclose(at(src, clock, 0.05).position_mm, [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(at(src, clock, 0.075).position_mm, [5, 0, 0], atol=1e-12)
    np.testing.assert_allclose(at(src, clock, 0.1).position_mm, [10, 0, 0], atol=1e-12)
    np.testing.assert_allclose(at(src, clock, 0.2).position_mm, [10, 0, 0], atol=1e-12)


def test_a_new_event_mid_segment_continues_from_where_the_playback_is():
    clock = Clock()
    src = BrowserSource(clock=clock)
    src.set_connected(True)
    src.push([0.0, 0.0, 0.0], 0.0)
    src.push([10.0, 0.0, 0.0], 0.05)
    before = at(src, clock, 0.075).position_mm.copy()
    src.push([10.0, 8.0, 0.0], 0.075)
    np.testing.assert_allclose(at(src, clock, 0.075).position_mm, before, atol=1e-12)
    # new segment from (5, 0, 0) to (10, 8, 0) over the event interval 25 ms
    np.testing.assert_allclose(at(src, clock, 0.0875).position_mm, [7.5, 4, 0], atol=1e-12)
    np.testing.assert_allclose(at(src, clock, 0.1).position_mm, [10, 8, 0], atol=1e-12)


def test_a_ramp_of_events_is_played_back_exactly_one_event_interval_late():
    """Events at 15 Hz along a 30 mm/s ramp: the output is the ramp delayed by 1/15 s."""
    clock = Clock()
    src = BrowserSource(clock=clock)
    src.set_connected(True)
    dt = 1.0 / 15.0
    lags = []
    for k in range(30):
        src.push([30.0 * k * dt, 0.0, 0.0], k * dt)
        for j in range(1, 7):
            t = k * dt + j * dt / 7
            x = at(src, clock, t).position_mm[0]
            if k >= 2:
                lags.append(t - x / 30.0)
    np.testing.assert_allclose(lags, dt, atol=1e-9)


def test_an_idle_gizmo_stays_fresh_and_a_late_event_is_reached_within_100_ms():
    clock = Clock()
    src = BrowserSource(clock=clock)
    src.set_connected(True)
    src.push([1.0, 2.0, 3.0], 0.0)
    s = at(src, clock, 5.0)
    assert s.t_recv_s == 5.0 and s.position_mm.tolist() == [1.0, 2.0, 3.0]
    src.push([11.0, 2.0, 3.0], 5.0)  # after 5 s idle: the interval is clamped to 0.1 s
    np.testing.assert_allclose(at(src, clock, 5.05).position_mm, [6, 2, 3], atol=1e-12)
    np.testing.assert_allclose(at(src, clock, 5.1).position_mm, [11, 2, 3], atol=1e-12)


def test_idle_is_not_a_dropout_but_disconnection_is():
    clock = Clock()
    src = BrowserSource(clock=clock)
    dev = LiveInput(src, clock=clock)
    start = np.array([5.0, 5.0, 5.0])
    src.set_connected(True)
    src.push([0.0, 0.0, 0.0], 0.0)
    dev.reset(np.array([start, start + 1]), start, start + 1, 0.01)
    for k in range(100):  # 1 s with no event
        clock.t = 0.01 * k
        dev.read(0.0, start)
        assert dev.status.reason == "ok"
    src.set_connected(False)
    clock.t += 0.031
    dev.read(0.0, start)
    assert dev.status.held and dev.status.reason == "dropout"
    src.set_connected(True)
    src.push([50.0, 0.0, 0.0], clock.t)  # moved while away: re-anchored, no jump
    h = dev.read(0.0, start)
    assert dev.status.reason == "ok" and np.array_equal(h, start)


def test_bad_pushes_are_counted_and_ignored_and_buttons_are_one_sample_pulses():
    clock = Clock()
    src = BrowserSource(clock=clock)
    src.set_connected(True)
    assert src.push([1.0, 1.0, 1.0], 0.0)
    assert not src.push([math.nan, 0.0, 0.0], 0.01)
    assert not src.push([0.0, 2e4, 0.0], 0.02)
    assert at(src, clock, 1.0).position_mm.tolist() == [1.0, 1.0, 1.0]
    assert src.counters() == {"received": 3, "accepted": 1, "non_finite": 1, "out_of_range": 1}
    src.press_start()
    assert [at(src, clock, 1.0).start for _ in range(3)] == [True, False, False]
    src.press_estop()
    assert [at(src, clock, 1.0).estop for _ in range(2)] == [True, False]


def test_pushes_from_another_thread_while_reading():
    src = BrowserSource()
    src.set_connected(True)
    src.push([0.0, 0.0, 0.0])

    def pusher():
        for k in range(2000):
            src.push([k % 100, 0.0, 0.0])

    th = threading.Thread(target=pusher)
    th.start()
    while th.is_alive():
        p = src.latest().position_mm
        assert np.all(np.isfinite(p)) and 0.0 <= p[0] <= 99.0
    th.join()
    assert src.counters()["accepted"] == 2001


def test_the_gizmo_drives_the_hand_one_to_one_by_default():
    clock = Clock()
    src = BrowserSource(clock=clock)
    dev = LiveInput(src, clock=clock)
    start = np.array([5.0, 5.0, 5.0])
    src.set_connected(True)
    src.push(start, 0.0)  # the viewer puts the gizmo on the tool
    dev.reset(np.array([start, start + 1]), start, start + 1, 0.01)
    dev.read(0.0, start)
    src.push([15.0, 5.0, 2.0], 0.05)
    clock.t = 0.2
    np.testing.assert_allclose(dev.read(0.0, start), [15.0, 5.0, 2.0], atol=1e-12)
