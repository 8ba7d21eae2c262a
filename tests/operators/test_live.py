"""LiveInput: the safety rules (dropout, clutch edge, bad samples, e-stop), the mapping,
a dropout on a real UDP stream measured with the real clock, and conformance of every source.

``FakeSource`` stands in for a device where the rule itself is under test (a hand-set
clock makes ages exact); the dropout test uses a real loopback UDP stream and the real
clock. SpaceMouse and gamepad hardware does not exist here: their readers are fakes.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cosurg.errors import ConfigError, DataError
from cosurg.operators.base import InputDevice, check_input_device
from cosurg.operators.browser import BrowserSource
from cosurg.operators.gamepad import GamepadSource
from cosurg.operators.live import (
    DeviceSource,
    LiveInput,
    RawSample,
    check_device_source,
    make_device_source,
    make_sample,
)
from cosurg.operators.replay import ReplaySource
from cosurg.operators.spacemouse import SpaceMouseSource
from cosurg.operators.udp import UDPSender, UDPSource
from cosurg.task.mapping import TeleopConfig, Teleoperation


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class FakeSource:
    """A device stand-in: the test sets the newest sample by hand."""

    def __init__(self, clock: Clock, has_clutch: bool = True) -> None:
        self.name = "fake"
        self.has_clutch = has_clutch
        self.clock = clock
        self.sample: RawSample | None = None
        self.seq = 0
        self.opened = 0

    def send(self, pos, engaged=True, start=False, estop=False) -> None:
        self.sample = make_sample(
            pos, self.clock.t, engaged=engaged, start=start, estop=estop, seq=self.seq
        )
        self.seq += 1

    def open(self) -> None:
        self.opened += 1

    def latest(self) -> RawSample | None:
        return self.sample

    def counters(self) -> dict[str, int]:
        return {"received": self.seq, "accepted": self.seq}

    def close(self) -> None:
        pass


START = np.array([10.0, 20.0, 30.0])
REF = START + np.linspace(0, 1, 11)[:, None] * np.array([30.0, 0.0, 0.0])


def make(has_clutch=True, teleop=None):
    clock = Clock()
    src = FakeSource(clock, has_clutch)
    dev = LiveInput(src, teleop=teleop, clock=clock)
    return clock, src, dev


def tick(clock, dev, dt=0.01):
    clock.t += dt
    return dev.read(0.0, START)


def test_waiting_until_the_first_sample_then_anchored_at_the_start():
    clock, src, dev = make()
    h = dev.reset(REF, START, REF[-1], 0.01)
    assert np.array_equal(h, START)
    h = tick(clock, dev)
    assert dev.status.held and dev.status.reason == "waiting" and np.array_equal(h, START)
    assert dev.status.age_s == math.inf
    src.send([500.0, -40.0, 7.0])  # wherever the handle is, it maps to the start
    h = tick(clock, dev, 0.0)
    assert not dev.status.held and dev.status.reason == "ok" and np.array_equal(h, START)
    src.send([510.0, -40.0, 2.0])
    h = tick(clock, dev, 0.0)
    np.testing.assert_allclose(h, START + 0.2 * np.array([10.0, 0.0, -5.0]), atol=1e-12)


def test_scale_and_rotation_of_the_teleop_config():
    R = ((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0))  # 90 deg about z
    clock, src, dev = make(teleop=TeleopConfig(motion_scale=0.4, R_task_master=R))
    src.send([0.0, 0.0, 0.0])
    dev.reset(REF, START, REF[-1], 0.01)
    tick(clock, dev, 0.0)
    src.send([10.0, 0.0, 5.0])
    h = tick(clock, dev, 0.0)
    np.testing.assert_allclose(h, START + 0.4 * np.array([0.0, 10.0, 5.0]), atol=1e-12)


def test_dropout_holds_and_only_a_clutch_re_engage_resumes_without_a_jump():
    clock, src, dev = make(has_clutch=True)
    src.send([0.0, 0.0, 0.0])
    dev.reset(REF, START, REF[-1], 0.01)
    tick(clock, dev, 0.0)
    src.send([5.0, 0.0, 0.0])
    last = tick(clock, dev, 0.0)
    np.testing.assert_allclose(last, START + [1.0, 0.0, 0.0])
    clock.t += 0.030  # exactly the timeout: still fresh
    assert dev.read(0.0, START) is not None and dev.status.reason == "ok"
    clock.t += 0.001
    h = dev.read(0.0, START)
    assert dev.status.held and dev.status.reason == "dropout"
    assert math.isclose(dev.status.age_s, 0.031) and np.array_equal(h, last)
    # the stream comes back, the handle was moved meanwhile, the clutch still engaged
    for x in (50.0, 60.0, 70.0):
        src.send([x, 0.0, 0.0])
        h = tick(clock, dev, 0.0)
        assert dev.status.held and dev.status.reason == "dropout" and np.array_equal(h, last)
    src.send([70.0, 0.0, 0.0], engaged=False)
    h = tick(clock, dev, 0.0)
    assert dev.status.held and dev.status.reason == "clutch" and np.array_equal(h, last)
    src.send([80.0, 0.0, 0.0], engaged=True)  # the engaged edge: re-anchor here
    h = tick(clock, dev, 0.0)
    assert not dev.status.held and np.array_equal(h, last)
    src.send([85.0, 0.0, 0.0])
    h = tick(clock, dev, 0.0)
    np.testing.assert_allclose(h, last + [1.0, 0.0, 0.0], atol=1e-12)


def test_a_device_without_clutch_re_anchors_on_the_first_fresh_sample():
    clock, src, dev = make(has_clutch=False)
    src.send([0.0, 0.0, 0.0])
    dev.reset(REF, START, REF[-1], 0.01)
    tick(clock, dev, 0.0)
    src.send([5.0, 0.0, 0.0])
    last = tick(clock, dev, 0.0)
    h = tick(clock, dev, 0.05)
    assert dev.status.reason == "dropout" and np.array_equal(h, last)
    src.send([40.0, 0.0, 0.0])
    h = tick(clock, dev, 0.0)
    assert dev.status.reason == "ok" and np.array_equal(h, last)
    src.send([45.0, 0.0, 0.0])
    np.testing.assert_allclose(tick(clock, dev, 0.0), last + [1.0, 0.0, 0.0], atol=1e-12)


def test_the_clutch_open_holds_and_hand_motion_meanwhile_never_reaches_the_tool():
    clock, src, dev = make()
    src.send([0.0, 0.0, 0.0])
    dev.reset(REF, START, REF[-1], 0.01)
    tick(clock, dev, 0.0)
    src.send([10.0, 0.0, 0.0])
    last = tick(clock, dev)
    for x in (20.0, 100.0, -50.0):
        src.send([x, 0.0, 0.0], engaged=False)
        assert np.array_equal(tick(clock, dev), last) and dev.status.reason == "clutch"
    src.send([-50.0, 0.0, 0.0])
    assert np.array_equal(tick(clock, dev), last) and dev.status.reason == "ok"
    src.send([-45.0, 0.0, 0.0])
    np.testing.assert_allclose(tick(clock, dev), last + [1.0, 0.0, 0.0], atol=1e-12)


def test_a_bad_sample_that_slips_through_a_source_is_never_applied():
    clock, src, dev = make()
    src.send([0.0, 0.0, 0.0])
    dev.reset(REF, START, REF[-1], 0.01)
    last = tick(clock, dev, 0.0)
    for bad in ([math.nan, 0.0, 0.0], [0.0, math.inf, 0.0], [0.0, 0.0, 2e4]):
        src.send(bad)
        h = tick(clock, dev, 0.0)
        assert dev.status.held and dev.status.reason == "bad_sample"
        assert np.array_equal(h, last)
    src.send([5.0, 0.0, 0.0])
    np.testing.assert_allclose(tick(clock, dev, 0.0), last + [1.0, 0.0, 0.0], atol=1e-12)


def test_estop_latches_until_reset():
    clock, src, dev = make()
    src.send([0.0, 0.0, 0.0])
    dev.reset(REF, START, REF[-1], 0.01)
    last = tick(clock, dev, 0.0)
    src.send([1.0, 0.0, 0.0], estop=True)
    h = tick(clock, dev, 0.0)
    assert dev.status.held and dev.status.reason == "estop" and dev.status.estop
    assert np.array_equal(h, last)
    src.send([2.0, 0.0, 0.0])
    tick(clock, dev, 0.0)
    assert dev.status.reason == "estop" and dev.status.estop
    dev.reset(REF, START, REF[-1], 0.01)
    tick(clock, dev, 0.0)
    assert dev.status.reason == "ok" and not dev.status.estop
    dev.trigger_estop()
    tick(clock, dev, 0.0)
    assert dev.status.reason == "estop" and dev.status.held


def test_start_pressed_is_the_rising_edge_between_reads():
    clock, src, dev = make()
    src.send([0.0, 0.0, 0.0])
    dev.reset(REF, START, REF[-1], 0.01)
    pressed = []
    for b in (False, True, True, True, False, True, False):
        src.send([0.0, 0.0, 0.0], start=b)
        tick(clock, dev, 0.0)
        pressed.append(dev.status.start_pressed)
    assert pressed == [False, True, False, False, False, True, False]


def test_status_is_one_object_updated_in_place_and_reads_return_new_arrays():
    clock, src, dev = make()
    src.send([0.0, 0.0, 0.0])
    dev.reset(REF, START, REF[-1], 0.01)
    st = dev.status
    a = tick(clock, dev, 0.0)
    b = tick(clock, dev, 0.0)
    assert dev.status is st and a is not b
    assert isinstance(dev, InputDevice)


def test_timeout_must_be_positive():
    with pytest.raises(ConfigError, match="timeout_s"):
        LiveInput(FakeSource(Clock()), timeout_s=0.0)


# -- a real UDP stream stopped mid-run ---------------------------------------------------------


class Streamer:
    """Streams a handle moving at 20 mm/s along x over loopback UDP at ``rate_hz``."""

    def __init__(self, port: int, rate_hz: float = 500.0) -> None:
        self.tx = UDPSender(port=port)
        self.period = 1.0 / rate_hz
        self.x = 0.0
        self.engaged = True
        self.running = threading.Event()
        self.quit = False
        self.sent_t: list[float] = []
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        t_next = time.monotonic()
        while not self.quit:
            if self.running.is_set():
                self.tx.send([self.x, 0.0, 0.0], engaged=self.engaged)
                self.sent_t.append(time.monotonic())
                self.x += 20.0 * self.period
            t_next += self.period
            time.sleep(max(t_next - time.monotonic(), 0.0))

    def stop(self) -> None:
        self.quit = True
        self.thread.join()
        self.tx.close()


def run_loop(dev: LiveInput, duration_s: float, log: list, period_s: float = 0.001) -> None:
    """Read ``dev`` every ``period_s``; log (t of the read, held, reason, hand, seq, age)."""
    t_next = time.monotonic()
    end = t_next + duration_s
    while t_next < end:
        t = time.monotonic()
        h = dev.read(0.0, START)
        st = dev.status
        log.append((t, st.held, st.reason, h, st.seq, st.age_s))
        t_next += period_s
        time.sleep(max(t_next - time.monotonic(), 0.0))


def _stop_and_resume(src: UDPSource, dev: LiveInput, s: Streamer) -> bool:
    """One run of the scenario; False if the machine stalled the stream while it ran."""
    s.engaged = True
    s.running.set()
    time.sleep(0.05)
    dev.reset(REF, START, REF[-1], 0.001)
    log: list = []
    run_loop(dev, 0.15, log)  # streaming
    s.running.clear()
    time.sleep(0.005)
    t_last_recv = src.latest().t_recv_s
    last_seq = src.latest().seq
    run_loop(dev, 0.1, log)  # the stream is stopped
    streaming = [r for r in log if r[0] < t_last_recv]
    if max(r[5] for r in streaming[1:]) > 0.030:
        return False  # a real gap of > 30 ms in the stream (a loaded machine): not this test
    # while it streamed, nothing was held
    assert not any(r[1] for r in streaming[1:]), "held while the stream was running"
    # held from the first read more than 30 ms after the last sample, and not before
    k = next(k for k, r in enumerate(log) if r[2] != "ok" and k >= len(streaming))
    assert all(r[1] and r[2] == "dropout" for r in log[k:])
    detection_ms = (log[k][0] - t_last_recv) * 1e3
    previous_ms = (log[k - 1][0] - t_last_recv) * 1e3
    print(
        f"\ndropout detected {detection_ms:.1f} ms after the last sample was received "
        f"(timeout 30 ms; the read before, at {previous_ms:.1f} ms, was not held)"
    )
    # not early (0.5 ms: the read's own clock is read a little after the logged time), and
    # not late: the read before it was still within the timeout
    assert detection_ms > 29.5 and previous_ms <= 30.0
    # the last sample received was applied, then the hand froze
    last_ok = log[k - 1]
    assert last_ok[4] == last_seq
    assert all(np.array_equal(r[3], last_ok[3]) for r in log[k:])

    # the stream resumes with the clutch still engaged: still held, hand frozen
    s.running.set()
    run_loop(dev, 0.1, log)
    assert dev.status.reason == "dropout" and dev.status.age_s <= 0.030
    assert np.array_equal(log[-1][3], last_ok[3])
    # release and re-engage the clutch: motion resumes from the same hand
    s.engaged = False
    run_loop(dev, 0.05, log)
    assert dev.status.reason in ("clutch", "dropout")
    s.engaged = True
    run_loop(dev, 0.2, log)
    if dev.status.reason != "ok":
        return False  # the stream stalled again: a real dropout
    hands = np.array([r[3] for r in log])
    steps = np.linalg.norm(np.diff(hands, axis=0), axis=1)
    # 20 mm/s of handle at scale 0.2 is 4 mm/s of hand: a few um per 1 ms read
    print(f"largest hand step over the run: {steps.max() * 1e3:.1f} um")
    assert steps.max() < 0.2
    assert hands[-1][0] > last_ok[3][0] + 0.2  # it moves again
    return True


def test_a_stopped_udp_stream_holds_within_30_ms_and_a_re_clutch_resumes_without_a_jump():
    src = UDPSource(port=0)
    dev = LiveInput(src)
    dev.open()
    s = Streamer(src.port)
    try:
        # a run in which the loaded machine itself stalls the stream by > 30 ms proves
        # nothing about the rule: run again (at most 5 times)
        assert any(_stop_and_resume(src, dev, s) for _ in range(5))
    finally:
        s.stop()
        dev.close()


# -- conformance of every source ----------------------------------------------------------


class FakeStickReader:
    """Stands in for a SpaceMouse/gamepad (no such hardware here): a steady deflection."""

    def poll(self):
        return ((0.5, 0.0, -0.2), True, False, False)

    def close(self) -> None:
        pass


def _sources(tmp_path):
    csv = tmp_path / "hand.csv"
    t = np.arange(0, 5.0, 0.01)
    csv.write_text("t,x,y,z\n" + "".join(f"{a:.2f},{10 * a:.3f},0,0\n" for a in t))
    udp = UDPSource(port=0)
    browser = BrowserSource()
    browser.set_connected(True)
    browser.push([1.0, 2.0, 3.0])
    return {
        "udp": udp,
        "replay": ReplaySource(csv),
        "browser": browser,
        "gamepad": GamepadSource(reader_factory=FakeStickReader),
        "spacemouse": SpaceMouseSource(reader_factory=FakeStickReader),
    }


@pytest.mark.parametrize("name", ["udp", "replay", "browser", "gamepad", "spacemouse"])
def test_every_source_passes_check_input_device_and_check_device_source(name, tmp_path):
    src: DeviceSource = _sources(tmp_path)[name]
    streamer = None
    if isinstance(src, UDPSource):
        src.open()
        streamer = Streamer(src.port, 1000.0)
        streamer.running.set()
    try:
        check_device_source(src)  # closes it: LiveInput opens it again
        if isinstance(src, BrowserSource):
            src.set_connected(True)  # closing a browser source disconnects it
        dev = LiveInput(src)
        check_input_device(dev, n_ticks=300, period_s=0.001)
        dev.reset(REF, START, REF[-1], 0.01)
        deadline = time.monotonic() + 2.0
        dev.read(0.0, START)
        while dev.status.reason != "ok" and time.monotonic() < deadline:
            if streamer is not None and dev.status.reason == "dropout":
                # A host stall of > 30 ms under load is a dropout, and a clutched device
                # clears it only on a re-engage: do what the participant does.
                streamer.engaged = False
                time.sleep(0.02)
                dev.read(0.0, START)
                streamer.engaged = True
            time.sleep(0.002)
            dev.read(0.0, START)
        assert dev.status.reason == "ok", dev.status
    finally:
        if streamer is not None:
            streamer.stop()
        src.close()


def test_registry_resolves_every_name(tmp_path):
    csv = tmp_path / "h.csv"
    csv.write_text("t,x,y,z\n0,0,0,0\n1,1,1,1\n")
    assert isinstance(make_device_source("udp", port=0), UDPSource)
    assert isinstance(make_device_source("browser"), BrowserSource)
    assert isinstance(make_device_source("gamepad"), GamepadSource)
    assert isinstance(make_device_source("spacemouse"), SpaceMouseSource)
    r = make_device_source(f"replay:{csv}")
    assert isinstance(r, ReplaySource) and r.duration_s == 1.0


def test_registry_errors_name_the_choices_and_the_option():
    with pytest.raises(ConfigError, match="udp, spacemouse, gamepad, browser, replay:FILE"):
        make_device_source("omega7")
    with pytest.raises(ConfigError, match="replay:FILE"):
        make_device_source("replay:")
    with pytest.raises(ConfigError, match="'udp'.*prot"):
        make_device_source("udp", prot=1)
    with pytest.raises(DataError, match="no such replay file"):
        make_device_source("replay:/nonexistent/hand.csv")


@given(
    st.lists(
        st.tuples(st.lists(st.floats(-500.0, 500.0), min_size=3, max_size=3), st.booleans()),
        min_size=1,
        max_size=40,
    ),
    st.floats(0.05, 2.0),
)
@settings(max_examples=60, deadline=None)
def test_the_mapping_equals_teleoperation_map_through_clutch_cycles(steps, scale):
    """LiveInput's float mapping against cosurg.task.mapping.Teleoperation itself."""
    R = ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    cfg = TeleopConfig(motion_scale=scale, R_task_master=R)
    clock, src, dev = make(teleop=cfg)
    ref = Teleoperation(cfg)
    src.send([0.0, 0.0, 0.0])
    dev.reset(REF, START, REF[-1], 0.01)
    ref.reset([0.0, 0.0, 0.0], START)
    prev = tick(clock, dev, 0.0)
    was_engaged = True
    for pos, engaged in steps:
        src.send(pos, engaged=engaged)
        h = tick(clock, dev, 0.0)
        if engaged and not was_engaged:  # re-anchor at the engaging sample, at the last hand
            ref.reset(pos, prev)
        ref.set_clutch(not engaged)
        prev = ref.map(pos)
        np.testing.assert_allclose(h, prev, rtol=0, atol=1e-9)
        was_engaged = engaged


def test_trial_counters_count_since_reset():
    src = UDPSource(port=0)
    dev = LiveInput(src)
    dev.open()
    try:
        with UDPSender(port=src.port) as tx:
            for _ in range(5):
                tx.send([0.0, 0.0, 0.0])
            tx.send_raw(b"junk")
            deadline = time.monotonic() + 2
            while src.counters()["received"] < 6 and time.monotonic() < deadline:
                time.sleep(0.001)
            dev.reset(REF, START, REF[-1], 0.01)
            for _ in range(3):
                tx.send([0.0, 0.0, 0.0])
            tx.send_raw(b"junk")
            tx.send_raw(b"junk")
            while src.counters()["received"] < 11 and time.monotonic() < deadline:
                time.sleep(0.001)
        c = dev.trial_counters()
        assert c["received"] == 5 and c["bad_size"] == 2
        assert c["accepted"] + c["flood_dropped"] == 3
        assert dev.counters()["received"] == 11
    finally:
        dev.close()
