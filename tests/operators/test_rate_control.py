"""Rate control (SpaceMouse, gamepad): the integration function exactly, the poll thread, the
button mappings, and the real drivers with no device attached.

No SpaceMouse or gamepad exists on this machine: the device readers are fakes (said in each
test). pygame's joystick and pyspacemouse themselves run for real, and must report that no
device is connected.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from cosurg.errors import ConfigError, DeviceError
from cosurg.operators.gamepad import GamepadMapping, GamepadSource, PygameGamepadReader
from cosurg.operators.live import LiveInput
from cosurg.operators.rate_control import RateControlSource, rate_step, rate_velocity
from cosurg.operators.spacemouse import PyspacemouseReader, SpaceMouseSource


@pytest.mark.parametrize(
    ("d", "v"),
    [
        (0.0, 0.0),
        (0.1, 0.0),
        (-0.1, 0.0),
        (0.05, 0.0),
        (0.55, 50.0),
        (-0.55, -50.0),
        (1.0, 100.0),
        (-1.0, -100.0),
        (3.0, 100.0),
        (-7.0, -100.0),
        (math.nan, 0.0),
        (math.inf, 0.0),
        (0.19, 10.0),
    ],
)
def test_rate_velocity_dead_band_and_scaling(d, v):
    assert rate_velocity(d, 100.0, 0.1) == pytest.approx(v, abs=1e-12)


def test_rate_step_integrates_exactly():
    p = rate_step((1.0, 2.0, 3.0), (1.0, -0.55, 0.1), 0.01, 100.0, 0.1)
    assert p == pytest.approx((2.0, 1.5, 3.0), abs=1e-12)
    # zero dead band: v = 40 * d
    assert rate_step((0.0, 0.0, 0.0), (0.5, -0.25, 1.0), 0.5, 40.0, 0.0, 1.0) == pytest.approx(
        (10.0, -5.0, 20.0), abs=1e-12
    )


def test_rate_step_clips_the_step_and_the_position():
    assert rate_step((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), 1.0, 100.0, 0.1, 0.05) == pytest.approx(
        (5.0, 5.0, 5.0)
    )
    assert rate_step((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), -0.2) == (0.0, 0.0, 0.0)
    assert rate_step((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), math.nan) == (0.0, 0.0, 0.0)
    assert rate_step((9_999.0, -9_999.0, 0.0), (1.0, -1.0, 0.0), 0.05, 100.0, 0.1) == (
        10_000.0,
        -10_000.0,
        0.0,
    )


class ScriptedReader:
    """Fake device reader (no SpaceMouse/gamepad hardware here): returns scripted states."""

    def __init__(self, states, fail_after=None):
        self.states = list(states)
        self.n = 0
        self.fail_after = fail_after
        self.closed = False

    def poll(self):
        self.n += 1
        if self.fail_after is not None and self.n > self.fail_after:
            raise OSError("device unplugged")
        return self.states[min(self.n - 1, len(self.states) - 1)]

    def close(self):
        self.closed = True


def test_the_poll_thread_integrates_the_deflection_over_real_time():
    """Fake reader: full deflection on x, half on -z (past the dead band 0.1)."""
    reader = ScriptedReader([((1.0, 0.0, -0.55), True, False, False)])
    # max_dt_s large: a poll delayed by a loaded machine is integrated in full, exactly
    src = RateControlSource(lambda: reader, has_clutch=False, poll_hz=200.0, max_dt_s=10.0)
    src.open()
    time.sleep(0.1)
    a = src.latest()
    time.sleep(0.2)
    b = src.latest()
    src.close()
    dt = b.t_recv_s - a.t_recv_s
    assert dt > 0.1
    np.testing.assert_allclose(
        b.position_mm - a.position_mm, [100.0 * dt, 0.0, -50.0 * dt], atol=1e-9
    )
    assert b.seq > a.seq and reader.closed
    c = src.counters()
    assert c["received"] == c["accepted"] > 0 and c["read_errors"] == 0


def test_a_failing_device_stops_the_stream_into_a_dropout():
    """Fake reader that fails after 5 polls, as an unplugged device would."""
    reader = ScriptedReader([((0.0, 0.0, 0.0), True, False, False)], fail_after=5)
    src = GamepadSource(reader_factory=lambda: reader, poll_hz=500.0)
    dev = LiveInput(src)
    start = np.zeros(3)
    dev.reset(np.array([start, start + 1]), start, start + 1, 0.01)
    deadline = time.monotonic() + 5.0
    while src.error is None and time.monotonic() < deadline:
        time.sleep(0.005)
    time.sleep(0.05)
    dev.read(0.0, start)
    assert dev.status.held and dev.status.reason == "dropout"
    assert src.counters()["read_errors"] == 1 and "device unplugged" in src.error
    assert src.counters()["accepted"] == 5
    dev.close()


def test_open_reports_a_missing_device():
    def absent():
        raise DeviceError("fake: no device")

    with pytest.raises(DeviceError, match="fake: no device"):
        SpaceMouseSource(reader_factory=absent).open()
    with pytest.raises(ConfigError, match="dead_band"):
        GamepadSource(dead_band=1.0)


def test_real_pygame_with_no_gamepad_attached_says_so():
    pytest.importorskip("pygame", reason="pygame (cosurg[devices]) is not installed")
    with pytest.raises(DeviceError, match="no gamepad found"):
        PygameGamepadReader()
    with pytest.raises(DeviceError, match="no gamepad found"):
        GamepadSource().open()


def test_real_pyspacemouse_with_no_spacemouse_attached_says_so():
    pytest.importorskip("pyspacemouse", reason="pyspacemouse (cosurg[devices]) is not installed")
    with pytest.raises(DeviceError, match="no SpaceMouse found"):
        PyspacemouseReader()
    with pytest.raises(DeviceError, match="no SpaceMouse found"):
        SpaceMouseSource().open()


class FakeJoystick:
    """Stands in for a pygame joystick (no gamepad here): 6 axes, 8 buttons."""

    def __init__(self, axes, buttons):
        self.axes, self.buttons = axes, buttons

    def get_axis(self, i):
        return self.axes[i]

    def get_button(self, i):
        return self.buttons[i]


class FakePygame:
    class event:
        pumped = 0

        @classmethod
        def pump(cls):
            cls.pumped += 1


def test_gamepad_mapping_axes_signs_and_buttons():
    """Fake joystick: the default mapping of the module docstring."""
    r = object.__new__(PygameGamepadReader)
    r.mapping = GamepadMapping()
    r._pg = FakePygame
    r._js = FakeJoystick([0.3, 0.5, -1.0, 0.0, -0.7, -1.0], [1, 0, 0, 0, 0, 1, 0, 0])
    defl, engaged, start, estop = r.poll()
    assert defl == pytest.approx((0.3, -0.5, 0.7)) and engaged and start and not estop
    r._js = FakeJoystick([0.0] * 6, [0, 0, 0, 0, 0, 0, 1, 0])
    defl, engaged, start, estop = r.poll()
    assert not engaged and not start and estop and FakePygame.event.pumped == 2


class FakeSpaceMouse:
    """Stands in for pyspacemouse's device (no SpaceMouse here): queued HID states."""

    def __init__(self, states):
        self.states = states
        self.i = 0

    def read(self):
        if self.i < len(self.states) - 1:
            self.i += 1
        return self.states[self.i]


class State:
    def __init__(self, t, x, y, z, buttons):
        self.t, self.x, self.y, self.z, self.buttons = t, x, y, z, buttons


def test_spacemouse_poll_drains_queued_reports_and_maps_buttons():
    """Fake HID device: the newest of the queued states is used."""
    r = object.__new__(PyspacemouseReader)
    from cosurg.operators.spacemouse import SpaceMouseMapping

    r.mapping = SpaceMouseMapping()
    r._dev = FakeSpaceMouse(
        [State(0, 0, 0, 0, [0, 0]), State(1, 0.1, 0, 0, [0, 0]), State(2, 0.2, -0.3, 0.4, [1, 0])]
    )
    defl, engaged, start, estop = r.poll()
    assert defl == pytest.approx((0.2, -0.3, 0.4)) and engaged and start and not estop
    r._dev = FakeSpaceMouse([State(3, 0, 0, 0, [0, 1])])
    assert r.poll()[3] is True


def test_a_reopened_source_continues_from_its_handle_position():
    """Fake reader: deflection on x, then at rest after a close/open (no jump back to 0)."""
    moving = ScriptedReader([((1.0, 0.0, 0.0), True, False, False)])
    still = ScriptedReader([((0.0, 0.0, 0.0), True, False, False)])
    readers = iter([moving, still])
    src = RateControlSource(lambda: next(readers), has_clutch=False, poll_hz=200.0)
    src.open()
    time.sleep(0.05)
    src.close()
    before = src.latest()
    assert before.position_mm[0] > 0.0
    src.open()
    time.sleep(0.05)
    after = src.latest()
    src.close()
    assert after.seq > before.seq
    assert after.position_mm.tolist() == before.position_mm.tolist()
