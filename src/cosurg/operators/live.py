"""Live input devices: a raw device stream -> safety checks -> teleoperation -> hand [mm, task].

This is the contract between the input devices (``cosurg.operators.udp``, ``replay``,
``spacemouse``, ``gamepad``, ``browser``) and the real-time loop (``cosurg live``).

**Layers.**

1. A :class:`DeviceSource` is a raw stream of :class:`RawSample` (handle position in the
   *device* frame [mm], buttons, receive time). It validates what it receives, rejects and
   counts bad data (:meth:`DeviceSource.counters`) and keeps only the newest accepted sample,
   which :meth:`DeviceSource.latest` returns without ever blocking the control loop.
2. :class:`LiveInput` wraps a source as a :class:`cosurg.operators.base.InputDevice`:
   ``read(t_s, tool_mm)`` returns the hand in the *task* frame [mm] after the mapping of
   :class:`cosurg.task.mapping.Teleoperation` (motion scale 0.2, rotation, clutch; computed
   on plain floats here, ~1 us, and tested equal to ``Teleoperation.map``), and after
   each call :attr:`LiveInput.status` (a :class:`LiveStatus`, updated in place) tells the loop
   whether it must hold the tool this tick.
3. :func:`make_device_source` is the only place that names concrete sources:
   ``"udp"``, ``"spacemouse"``, ``"gamepad"``, ``"browser"``, ``"replay:FILE"``. (The
   ``simulated`` device of ``cosurg live`` is a :class:`~cosurg.operators.SimulatedParticipant`
   and is not a source.)

**Contract of** :class:`RawSample` (frozen, slots): ``position_mm`` (3,) float64 handle
position, device frame [mm] (read-only array); ``t_device_s`` device clock [s] (may be NaN;
informational, never used for control); ``t_recv_s`` ``time.monotonic()`` (or the source's
``clock``) at receipt [s] (UDP: the kernel's arrival time); ``engaged`` clutch engaged =
the hand drives the tool; ``start`` start/next button held; ``estop`` e-stop requested;
``seq`` sequence number.

**Contract of** :class:`DeviceSource`: ``name: str``; ``has_clutch: bool`` (True if the
device has a physical clutch / dead-man button that the participant can release and
re-engage); optionally ``default_teleop: TeleopConfig`` (the mapping :class:`LiveInput`
uses when given none: the browser gizmo, drawn in the task frame, maps 1:1); ``open()``
starts sockets/threads, idempotent, may raise :class:`DeviceError`;
``latest() -> RawSample | None`` newest accepted sample, non-blocking, thread-safe;
``counters() -> dict[str, int]`` with at least ``received`` and ``accepted`` and one count per
rejection reason of the source (UDP: ``bad_size``, ``bad_magic``, ``bad_version``,
``bad_flags``, ``non_finite``, ``out_of_range``, ``stale_seq``, ``flood_dropped``), such that
``received == accepted + sum(rejections)``; ``close()`` idempotent.
:func:`check_device_source` checks a source's conformance.

**Safety rules of** :class:`LiveInput` (``status.reason``, first that applies):

- ``"estop"``: a fresh sample had the e-stop bit, or :meth:`LiveInput.trigger_estop` was called
  (page button, Ctrl-C). Latched until :meth:`LiveInput.reset`. Held.
- ``"waiting"``: no sample yet since :meth:`LiveInput.open`. Held; the hand is the start.
- ``"dropout"``: the newest sample is older than ``timeout_s`` (30 ms), or a dropout happened
  and has not been cleared yet. Held; the returned hand is the last valid one. A device with
  a clutch (``has_clutch``) clears it only with a *fresh engaged edge* (a fresh sample with
  ``engaged`` False, then one with ``engaged`` True): holding the clutch through a dropout is
  not enough, as on the dVRK. A device with no clutch (replay, browser, SpaceMouse) clears it
  on the first fresh sample. Either way the hand-to-handle offset is re-registered at that
  sample, so the hand is continuous (no jump) and the tool never jumps.
- ``"bad_sample"``: a sample with a NaN/inf or a coordinate beyond +-10 000 mm reached
  :class:`LiveInput` (sources reject them; this is a second guard). Held; never applied.
- ``"clutch"``: the clutch is open (``engaged`` False). Held; re-engaging re-anchors.
- ``"ok"``: the hand follows the handle; not held.

On every hold the returned hand is the last valid hand, so a loop that ignores ``held``
still never sees a jump or a bad value; but the loop must skip the autonomy step and hold the
tool when ``status.held``. ``status.start_pressed`` is the rising edge of the start button
since the previous ``read`` (reported even while held), ``status.estop`` the latched
e-stop, ``status.age_s`` the age of the newest sample [s] (inf if none), plus ``engaged``
and ``seq`` of the newest sample (additions to the issue's contract).

``reset(reference_mm, start_mm, target_mm, period_s, seed)`` opens the source if needed,
clears the e-stop and the dropout state, snapshots the counters, and anchors the current
handle (or, if no sample has arrived yet, the first fresh one) to the hand ``start_mm``.

**Use from the real-time loop** (``cosurg live``)::

    src = make_device_source("udp", port=udp_port)   # or "browser", "replay:FILE", ...
    dev = LiveInput(src)                              # teleop=TeleopConfig(...) to change
    dev.open()                                        # sockets up; src.port is the real port
    ...                                               # before a trial: dev.read(...) and
                                                      # dev.status.start_pressed for Start
    hand = dev.reset(reference, start, target, period_s)
    while running:                                    # one period
        hand = dev.read(t, tool)                      # never blocks; a new (3,) array
        st = dev.status                               # same object every tick
        done = task.tick(hand, hold=st.held)          # held: no autonomy step, tool holds
        if st.estop: abort the trial                  # latched
    per_trial = dev.trial_counters()                  # counters since reset, to store
    dev.trigger_estop()                               # page button / Ctrl-C (any thread)
    dev.close()

``BrowserSource`` (``cosurg.operators.browser``) is fed by the viewer: ``push(position_mm,
t_s=None)`` from the gizmo's update callback (device frame = the gizmo's position in mm;
any thread), ``set_connected(True/False)`` when a client connects or leaves (disconnected =
dropout; connected but idle = fresh), ``press_start()`` / ``press_estop()`` for the page
buttons if they should go through the device (each is seen by exactly one ``latest()``).
``ReplaySource.finished`` tells when a replay has ended. ``UDPSource.port`` /
``UDPSource.address`` give the bound port/address once opened.
"""

from __future__ import annotations

import inspect
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosurg.errors import ConfigError
from cosurg.task.mapping import TeleopConfig

FloatArray = NDArray[np.float64]

MAX_COORD_MM = 10_000.0
"""Largest accepted |coordinate| of a device handle [mm]; beyond it a sample is rejected."""

DEFAULT_TIMEOUT_S = 0.03
"""No fresh sample for this long is a dropout [s] (issue #7 §5)."""

REASONS = ("ok", "waiting", "dropout", "bad_sample", "clutch", "estop")
"""Every value of :attr:`LiveStatus.reason`."""


@dataclass(frozen=True, slots=True)
class RawSample:
    """One device sample as received (see the module docstring).

    Attributes:
        position_mm: (3,) handle position in the device frame [mm], read-only.
        t_device_s: device clock [s], NaN if the device has none.
        t_recv_s: source clock (``time.monotonic()``) at receipt [s].
        engaged: clutch engaged (the hand drives the tool).
        start: start/next button held.
        estop: e-stop requested.
        seq: sequence number.
    """

    position_mm: FloatArray
    t_device_s: float
    t_recv_s: float
    engaged: bool
    start: bool
    estop: bool
    seq: int


def make_sample(
    position_mm: ArrayLike,
    t_recv_s: float,
    *,
    t_device_s: float = math.nan,
    engaged: bool = True,
    start: bool = False,
    estop: bool = False,
    seq: int = 0,
) -> RawSample:
    """A :class:`RawSample` with a fresh read-only float64 copy of ``position_mm`` (3,)."""
    p = np.array(position_mm, dtype=np.float64).reshape(3)
    p.flags.writeable = False
    return RawSample(
        p, float(t_device_s), float(t_recv_s), bool(engaged), bool(start), bool(estop), int(seq)
    )


def sample_is_valid(s: RawSample) -> bool:
    """True if the handle position is finite and within ``MAX_COORD_MM`` on every axis."""
    p = s.position_mm
    x, y, z = float(p[0]), float(p[1]), float(p[2])
    return (
        math.isfinite(x)
        and math.isfinite(y)
        and math.isfinite(z)
        and abs(x) <= MAX_COORD_MM
        and abs(y) <= MAX_COORD_MM
        and abs(z) <= MAX_COORD_MM
    )


@runtime_checkable
class DeviceSource(Protocol):
    """A raw device stream (see the module docstring for the full contract)."""

    name: str
    has_clutch: bool

    def open(self) -> None:
        """Start sockets/threads (idempotent). Raises DeviceError if the device is absent."""
        ...

    def latest(self) -> RawSample | None:
        """Newest accepted sample, or None before the first; never blocks."""
        ...

    def counters(self) -> dict[str, int]:
        """A copy of the counts: received, accepted and one per rejection reason."""
        ...

    def close(self) -> None:
        """Stop and release (idempotent)."""
        ...


def check_device_source(src: object, *, wait_s: float = 2.0) -> None:
    """Conformance check for a :class:`DeviceSource` that is streaming (or will once opened).

    Opens ``src`` (twice: ``open`` must be idempotent), waits up to ``wait_s`` for a
    sample, checks its fields, that ``latest`` is fast and that the counters add up
    (``received == accepted + rejections``), then closes it twice.

    Raises:
        ConfigError: naming the source and what was wrong.
    """
    who = f"device source {type(src).__name__}"
    for attr in ("open", "latest", "counters", "close"):
        if not callable(getattr(src, attr, None)):
            raise ConfigError(f"{who}: missing method {attr}()")
    if not isinstance(getattr(src, "name", None), str):
        raise ConfigError(f"{who}: missing attribute name: str")
    if not isinstance(getattr(src, "has_clutch", None), bool):
        raise ConfigError(f"{who}: missing attribute has_clutch: bool")
    assert isinstance(src, DeviceSource)
    src.open()
    src.open()
    try:
        deadline = time.monotonic() + wait_s
        s = src.latest()
        while s is None and time.monotonic() < deadline:
            time.sleep(0.002)
            s = src.latest()
        if s is None:
            raise ConfigError(f"{who}: no sample within {wait_s} s of open()")
        if not isinstance(s, RawSample):
            raise ConfigError(f"{who}: latest() returned {type(s).__name__}, not RawSample")
        p = s.position_mm
        if not (isinstance(p, np.ndarray) and p.shape == (3,) and p.dtype == np.float64):
            raise ConfigError(f"{who}: position_mm must be a float64 (3,) array, got {p!r}")
        if p.flags.writeable:
            raise ConfigError(f"{who}: position_mm must be read-only")
        if not sample_is_valid(s):
            raise ConfigError(f"{who}: latest() returned an invalid position {p}")
        if not (math.isfinite(s.t_recv_s) and s.t_recv_s <= time.monotonic() + 1e-3):
            raise ConfigError(f"{who}: t_recv_s {s.t_recv_s} is not a past monotonic time")
        t0 = time.perf_counter()
        for _ in range(100):
            src.latest()
        per_call_s = (time.perf_counter() - t0) / 100
        if per_call_s > 1e-3:
            raise ConfigError(
                f"{who}: latest() takes {per_call_s * 1e6:.0f} us; "
                "it must not block the control loop"
            )
        c = src.counters()
        if not (
            isinstance(c, dict)
            and "received" in c
            and "accepted" in c
            and all(isinstance(v, int) for v in c.values())
        ):
            raise ConfigError(
                f"{who}: counters() must be a dict of ints with 'received' "
                f"and 'accepted', got {c!r}"
            )
        rejected = sum(v for k, v in c.items() if k not in _INFO_COUNTERS)
        if c["received"] != c["accepted"] + rejected:
            raise ConfigError(f"{who}: counters do not add up: {c}")
        if c is src.counters():
            raise ConfigError(f"{who}: counters() must return a copy")
    finally:
        src.close()
        src.close()


_INFO_COUNTERS = frozenset({"received", "accepted", "resyncs", "read_errors", "kernel_dropped"})
"""Counters that are not rejection reasons (not part of ``received == accepted + ...``)."""


class LiveStatus:
    """What :meth:`LiveInput.read` decided this tick (one object, updated in place).

    Attributes:
        held: the loop must hold the tool this tick (no autonomy step, no hand motion).
        reason: one of :data:`REASONS`.
        start_pressed: rising edge of the start button since the previous read.
        estop: e-stop latched (until :meth:`LiveInput.reset`).
        age_s: age of the newest sample [s] (inf if none).
        engaged: clutch engaged in the newest sample.
        seq: sequence number of the newest sample (-1 if none).
    """

    __slots__ = ("held", "reason", "start_pressed", "estop", "age_s", "engaged", "seq")

    def __init__(self) -> None:
        self.held = True
        self.reason = "waiting"
        self.start_pressed = False
        self.estop = False
        self.age_s = math.inf
        self.engaged = False
        self.seq = -1

    def __repr__(self) -> str:
        return "LiveStatus(" + ", ".join(f"{k}={getattr(self, k)!r}" for k in self.__slots__) + ")"


class LiveInput:
    """A :class:`DeviceSource` as an :class:`~cosurg.operators.base.InputDevice`.

    Args:
        source: the raw stream.
        teleop: motion scale and rotation device -> task (default: the source's
            ``default_teleop`` if it has one, else scale 0.2 and no rotation).
        timeout_s: a sample older than this is a dropout [s] (30 ms).
        clock: the clock of the sources' ``t_recv_s`` (``time.monotonic``).
    """

    def __init__(
        self,
        source: DeviceSource,
        teleop: TeleopConfig | None = None,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (math.isfinite(timeout_s) and timeout_s > 0.0):
            raise ConfigError(
                f"live input timeout_s: expected a finite value > 0 s, got {timeout_s}"
            )
        self.source = source
        self.name = getattr(source, "name", type(source).__name__)
        self.timeout_s = float(timeout_s)
        self._clock = clock
        if teleop is None:
            teleop = getattr(source, "default_teleop", None) or TeleopConfig()
        self.teleop = teleop
        self._scale = float(self.teleop.motion_scale)
        self._R = tuple(tuple(float(v) for v in row) for row in self.teleop.R_task_master)
        self.has_clutch = bool(getattr(source, "has_clutch", False))
        self.status = LiveStatus()
        self._hand = (0.0, 0.0, 0.0)  # last valid hand [mm, task]
        self._anchor_handle = (0.0, 0.0, 0.0)  # [mm, device]
        self._anchor_hand = (0.0, 0.0, 0.0)  # [mm, task]
        self._counters0: dict[str, int] = {}
        self._opened = False
        self._estop = False
        self._need_anchor = True  # re-register handle -> hand at the next usable sample
        self._need_edge = False  # (clutched devices) a dropout waits for an engaged edge
        self._prev_engaged = False
        self._prev_start = False

    def open(self) -> None:
        """Open the source (idempotent), so that start presses are seen before a trial."""
        if not self._opened:
            self.source.open()
            self._opened = True

    def trigger_estop(self) -> None:
        """Latch the e-stop (page button, Ctrl-C); cleared by :meth:`reset`."""
        self._estop = True
        self.status.estop = True

    def counters(self) -> dict[str, int]:
        """The source's counters since it was opened."""
        return self.source.counters()

    def trial_counters(self) -> dict[str, int]:
        """The source's counters since the last :meth:`reset` (what a trial stores)."""
        c = self.source.counters()
        return {k: v - self._counters0.get(k, 0) for k, v in c.items()}

    def reset(
        self,
        reference_mm: ArrayLike,
        start_mm: ArrayLike,
        target_mm: ArrayLike,
        period_s: float,
        seed: int | None = None,
    ) -> FloatArray:
        """Start a trial: anchor the current handle (or the first fresh one) to ``start_mm``.

        Returns:
            (3,) the start hand position [mm, task].
        """
        start = np.asarray(start_mm, dtype=np.float64)
        if start.shape != (3,) or not np.all(np.isfinite(start)):
            raise ConfigError(
                f"live input start_mm: expected a finite (3,) position [mm], got {start_mm!r}"
            )
        self.open()
        self._counters0 = self.source.counters()
        self._hand = (float(start[0]), float(start[1]), float(start[2]))
        self._estop = False
        self._need_anchor = True
        self._need_edge = False
        s = self.source.latest()
        self._prev_start = bool(s.start) if s is not None else False
        self._prev_engaged = bool(s.engaged) if s is not None else False
        st = self.status
        st.held, st.reason, st.start_pressed, st.estop = True, "waiting", False, False
        st.age_s, st.engaged, st.seq = math.inf, False, -1
        return start.copy()

    def read(self, t_s: float, tool_mm: ArrayLike) -> FloatArray:
        """Hand position (3,) [mm, task frame] for this tick; see :attr:`status`.

        ``t_s`` and ``tool_mm`` are not used: a live hand does not depend on them.
        """
        st = self.status
        s = self.source.latest()
        if s is None:
            st.start_pressed = False
            st.estop = self._estop
            st.age_s = math.inf
            st.held, st.reason = True, ("estop" if self._estop else "waiting")
            return np.array(self._hand)
        age = self._clock() - s.t_recv_s
        fresh = age <= self.timeout_s
        st.age_s = age
        st.seq = s.seq
        st.engaged = s.engaged
        st.start_pressed = s.start and not self._prev_start
        self._prev_start = s.start
        if s.estop and fresh:
            self._estop = True
        st.estop = self._estop
        x, y, z = s.position_mm.tolist()
        valid = (
            -MAX_COORD_MM <= x <= MAX_COORD_MM  # False for NaN
            and -MAX_COORD_MM <= y <= MAX_COORD_MM
            and -MAX_COORD_MM <= z <= MAX_COORD_MM
        )
        if self._estop:
            reason = "estop"
        elif not fresh:
            reason = "dropout"
            self._need_anchor = True
            self._need_edge = self.has_clutch
        elif not valid:
            reason = "bad_sample"
        elif not s.engaged:
            reason = "clutch"
            self._need_anchor = True
            self._need_edge = False
        elif self._need_edge and self._prev_engaged:
            reason = "dropout"  # still engaged since the dropout: wait for a re-engage
        else:
            reason = "ok"
        if fresh and valid:
            self._prev_engaged = s.engaged
        if reason == "ok":
            if self._need_anchor:  # re-register: this handle is the current hand
                self._anchor_handle = (x, y, z)
                self._anchor_hand = self._hand
                self._need_anchor = self._need_edge = False
            # Teleoperation.map: hand = anchor_hand + scale * R_task_master @ (handle - anchor)
            ax, ay, az = self._anchor_handle
            dx, dy, dz = x - ax, y - ay, z - az
            (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._R
            k = self._scale
            hx, hy, hz = self._anchor_hand
            self._hand = (
                hx + k * (r00 * dx + r01 * dy + r02 * dz),
                hy + k * (r10 * dx + r11 * dy + r12 * dz),
                hz + k * (r20 * dx + r21 * dy + r22 * dz),
            )
        st.held = reason != "ok"
        st.reason = reason
        return np.array(self._hand)

    def close(self) -> None:
        """Close the source."""
        self.source.close()
        self._opened = False


# -- registry --------------------------------------------------------------------------

DEVICE_NAMES = ("udp", "spacemouse", "gamepad", "browser", "replay:FILE")
"""The device specs :func:`make_device_source` accepts."""


def make_device_source(spec: str, **kw: Any) -> DeviceSource:
    """The source named by ``spec``: "udp", "spacemouse", "gamepad", "browser", "replay:FILE".

    Keyword arguments go to the source's constructor (e.g. ``port=`` for "udp").

    Raises:
        ConfigError: an unknown name, a missing replay file name, or an option the source
            does not take.
    """
    name, _, arg = str(spec).partition(":")
    cls: Any
    args: tuple[Any, ...] = ()
    if name == "udp" and not arg:
        from cosurg.operators.udp import UDPSource as cls
    elif name == "spacemouse" and not arg:
        from cosurg.operators.spacemouse import SpaceMouseSource as cls
    elif name == "gamepad" and not arg:
        from cosurg.operators.gamepad import GamepadSource as cls
    elif name == "browser" and not arg:
        from cosurg.operators.browser import BrowserSource as cls
    elif name == "replay":
        if not arg:
            raise ConfigError(f"device {spec!r}: expected replay:FILE with a t,x,y,z CSV file")
        from cosurg.operators.replay import ReplaySource as cls

        args = (arg,)
    else:
        raise ConfigError(
            f"device {spec!r}: unknown device; expected one of {', '.join(DEVICE_NAMES)}"
        )
    try:
        inspect.signature(cls).bind(*args, **kw)
    except TypeError as exc:
        raise ConfigError(f"device {spec!r}: {exc}") from None
    src: DeviceSource = cls(*args, **kw)
    return src
