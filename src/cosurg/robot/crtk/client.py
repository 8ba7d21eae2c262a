"""A CRTK arm as a cosurg robot backend, written once for ROS 1 and ROS 2.

The limits, the rate limit and ``move_cp`` interpolation are the base class's
(:class:`~cosurg.robot.base.RobotBackend`), applied *before* anything is sent:
``servo_cp``/``servo_jp`` set a goal within the command limits, and every
``step(dt)`` sends the rate-limited setpoint (a command jump beyond the
per-period speed limits is clamped here, never on the arm) as ``servo_cp``
(dVRK tip convention, :mod:`~cosurg.robot.crtk.convert`) or ``servo_jp``, then
waits for the arm's next ``measured_cp``/``measured_js`` (and, up to 1.5 dt, for
``setpoint_js`` to echo the command), so the controller sees the arm's answer.

Safety across the wire:

* before the first servo command the arm must be ENABLED and homed
  (waits ``ready_timeout_s``, then a :class:`RobotError` saying what to do);
* once commanding, a FAULT, DISABLED or PAUSED state (or un-homing) raises
  :class:`RobotError` at the next call and nothing more is sent;
* no fresh ``measured_cp`` for ``silence_s`` (30 ms, checked again right before
  each send, and woken at that deadline rather than polled): the backend *holds*
  -- it sends nothing until fresh data is back (then it restarts from the arm's
  setpoint; :attr:`holds` counts it) -- and raises :class:`RobotError` after
  ``lost_s`` of silence;
* messages whose stamp is not newer than the last one (out of order) or older
  than ``silence_s`` (stale) are rejected and counted in :attr:`rejected`.

``reset(q)`` is a ``move_jp`` to q on the arm (waits until it is there).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from cosurg.errors import RobotError
from cosurg.robot.base import FloatArray, RobotBackend
from cosurg.robot.crtk.convert import JAW_NAME, WIRE_JOINT_NAMES, pose_from_wire, pose_to_wire
from cosurg.robot.crtk.transport import Transport
from cosurg.robot.psm import N_JOINTS, IKResult, PSMKinematics, forward

log = logging.getLogger("cosurg.crtk.client")

SILENCE_S = 0.03
"""No fresh ``measured_cp`` for this long [s]: hold and send nothing."""


class CRTKArm(RobotBackend):
    """A remote CRTK arm behind :class:`RobotBackend`.

    Args:
        transport: the ROS node.
        namespace: the arm's namespace, e.g. ``"PSM1"``.
        kinematics: the arm model for the local limits and IK (default Classic PSM + LND).
        q0: joints to move to after connecting (and enabling, if asked); default: stay.
        enable: send ``enable`` and ``home`` on connect (moves a real arm!).
        connect_timeout_s: wait this long for the arm's first messages.
        ready_timeout_s: wait this long for ENABLED and homed before a command.
        silence_s: hold after this long without a fresh ``measured_cp``.
        lost_s: raise after this long without one.
        move_timeout_s: longest ``reset`` move.
    """

    name = "crtk"

    def __init__(
        self,
        transport: Transport,
        namespace: str = "PSM1",
        kinematics: PSMKinematics | None = None,
        q0: ArrayLike | None = None,
        *,
        enable: bool = False,
        connect_timeout_s: float = 5.0,
        ready_timeout_s: float = 5.0,
        silence_s: float = SILENCE_S,
        lost_s: float = 1.0,
        move_timeout_s: float = 30.0,
    ) -> None:
        super().__init__(kinematics)
        self.t = transport
        self.ns = "/" + str(namespace).strip("/")
        self.silence_s, self.lost_s = float(silence_s), float(lost_s)
        self.ready_timeout_s, self.move_timeout_s = float(ready_timeout_s), float(move_timeout_s)
        self._cv = threading.Condition()
        self._last: dict[str, float] = {}  # last accepted stamp per topic
        self.rejected = {"out_of_order": 0, "stale": 0, "invalid": 0}
        """Counts of rejected incoming messages."""
        self.holds = 0
        """How many times the backend went into hold (silence)."""
        self.holding = False
        """True while holding for lack of fresh ``measured_cp``."""
        self.hold_started_s = math.nan
        """Monotonic time the current or last hold began [s]."""
        self.last_fresh_s = -math.inf
        """Monotonic time of the last fresh ``measured_cp`` [s]."""
        self.last_sent_s = -math.inf
        """Monotonic time of the last servo command sent [s]."""
        self.measured_stamp_s = -math.inf
        """The arm's stamp of the ``measured_js`` that :meth:`measured_js` returns [s]."""
        self._cp: tuple[float, FloatArray] | None = None
        self._js: tuple[float, FloatArray] | None = None
        self._sp: tuple[float, FloatArray] | None = None
        self._jaw = 0.0
        self._op: tuple[float, str, bool, bool] | None = None
        self._snap_q = np.asarray(self.kinematics.q_home, dtype=np.float64).copy()
        self._snap_T = forward(self._snap_q)
        self._mode = "jp"
        self._engaged = False
        self._jaw_sent = math.nan
        self._echo_misses = 0
        ns = self.ns
        self._pub_servo_cp = transport.publisher(f"{ns}/servo_cp", "pose")
        self._pub_servo_jp = transport.publisher(f"{ns}/servo_jp", "joints")
        self._pub_move_jp = transport.publisher(f"{ns}/move_jp", "joints")
        self._pub_jaw = transport.publisher(f"{ns}/jaw/servo_jp", "joints")
        self._pub_state = transport.publisher(f"{ns}/state_command", "string", latched=True)
        transport.subscribe(f"{ns}/measured_cp", "pose", self._on_cp)
        transport.subscribe(f"{ns}/measured_js", "joints", self._on_js("measured_js"))
        transport.subscribe(f"{ns}/setpoint_js", "joints", self._on_js("setpoint_js"))
        transport.subscribe(f"{ns}/jaw/measured_js", "joints", self._on_js("jaw"))
        transport.subscribe(f"{ns}/operating_state", "state", self._on_state)
        try:
            self._connect(float(connect_timeout_s))
            if enable:
                self.enable()
                self.home()
            if q0 is not None:
                self.reset(q0)
        except BaseException:
            self.close()
            raise

    # -- incoming (transport threads) ---------------------------------------------

    def _accept(self, topic: str, stamp: float, check_age: bool = True) -> bool:
        if not math.isfinite(stamp) or stamp <= self._last.get(topic, -math.inf):
            self.rejected["out_of_order"] += 1
            return False
        if check_age and self.t.now() - stamp > self.silence_s:
            self.rejected["stale"] += 1
            return False
        self._last[topic] = stamp
        return True

    def _on_cp(self, stamp: float, v: FloatArray) -> None:
        try:
            T = pose_from_wire(v)
        except RobotError:
            self.rejected["invalid"] += 1
            return
        with self._cv:
            if self._accept("measured_cp", stamp):
                self._cp = (stamp, T)
                self.last_fresh_s = time.monotonic()
                self._cv.notify_all()

    def _on_js(self, topic: str) -> Any:
        def cb(stamp: float, names: tuple[str, ...], pos: FloatArray, vel: FloatArray) -> None:
            n = 1 if topic == "jaw" else N_JOINTS
            if pos.shape != (n,) or not np.isfinite(pos).all():
                self.rejected["invalid"] += 1
                return
            with self._cv:
                if self._accept(topic, stamp):
                    if topic == "jaw":
                        self._jaw = float(pos[0])
                    elif topic == "measured_js":
                        self._js = (stamp, pos)
                    else:
                        self._sp = (stamp, pos)
                    self._cv.notify_all()

        return cb

    def _on_state(self, stamp: float, state: str, homed: bool, busy: bool) -> None:
        with self._cv:
            # Latched: the first one may be old, so only the order is checked.
            if self._accept("operating_state", stamp, check_age=False):
                self._op = (stamp, str(state), bool(homed), bool(busy))
                self._cv.notify_all()

    # -- waiting ------------------------------------------------------------------

    def _wait(self, cond: Any, timeout: float, wake: Any = None) -> bool:
        """Wait until ``cond()`` (re-checked on every accepted message) or ``timeout`` [s].

        ``wake()``: the monotonic time [s] at which ``cond`` may turn true with no
        message (a silence deadline); it is checked then, not polled.
        """
        end = time.monotonic() + timeout
        with self._cv:
            while not cond():
                now = time.monotonic()
                if now >= end:
                    return False
                until = end if wake is None else min(end, wake() + 1e-4)
                self._cv.wait(max(until - now, 1e-4))
            return True

    def _connect(self, timeout: float) -> None:
        if not self._wait(
            lambda: self._op is not None and self._cp is not None and self._js is not None, timeout
        ):
            missing = [
                n
                for n, v in (
                    ("operating_state", self._op),
                    ("measured_cp", self._cp),
                    ("measured_js", self._js),
                )
                if v is None
            ]
            raise RobotError(
                f"no CRTK arm at {self.ns}: no {', '.join(missing)} within "
                f"{timeout:g} s (is 'cosurg serve-crtk' or the dVRK console running"
                " on this ROS master / domain?)"
            )
        # Commands published before the arm's subscribers are connected are lost (ROS 1).
        cmds = [
            f"{self.ns}/{c}"
            for c in ("servo_cp", "servo_jp", "move_jp", "jaw/servo_jp", "state_command")
        ]
        end = time.monotonic() + timeout
        while any(self.t.subscribers(c) == 0 for c in cmds):
            if time.monotonic() > end:
                missing = [c for c in cmds if self.t.subscribers(c) == 0]
                raise RobotError(
                    f"{self.ns}: the arm does not subscribe to {', '.join(missing)}"
                    f" within {timeout:g} s"
                )
            time.sleep(0.01)
        self._snapshot()
        self._resync()

    def _snapshot(self) -> None:
        with self._cv:
            assert self._js is not None and self._cp is not None
            self.measured_stamp_s = self._js[0]
            self._snap_q = self._js[1].copy()
            self._snap_T = self._cp[1].copy()

    def _resync(self, goal: bool = True) -> None:
        """Restart the setpoint (and the goal) from where the arm is (its setpoint, else measured).

        After a hold only the setpoint restarts: the last command's goal is kept, and
        the rate limit takes the arm there from where it is.
        """
        with self._cv:
            src = self._sp if self._sp is not None else self._js
            q = src[1].copy() if src is not None else self._snap_q.copy()
        q = np.clip(q, self._lo, self._hi)
        self._setpoint[:] = q
        if goal:
            self._goal[:] = q
            self._move = None

    @property
    def operating_state(self) -> tuple[str, bool, bool]:
        """(state, is_homed, is_busy) as last reported by the arm."""
        with self._cv:
            if self._op is None:
                return ("UNKNOWN", False, False)
            return self._op[1], self._op[2], self._op[3]

    def _state_command(self, cmd: str, cond: Any, timeout: float, what: str) -> None:
        self._pub_state(self.t.now(), cmd)
        if not self._wait(cond, timeout):
            state, homed, busy = self.operating_state
            raise RobotError(
                f"{self.ns}: '{cmd}' sent, but the arm is {state} (homed: {homed},"
                f" busy: {busy}) after {timeout:g} s; expected {what}"
            )

    def enable(self, timeout_s: float = 5.0) -> None:
        """Send ``enable`` and wait for ENABLED."""
        self._check_open()
        self._state_command(
            "enable",
            lambda: self._op is not None and self._op[1] == "ENABLED",
            timeout_s,
            "ENABLED",
        )

    def home(self, timeout_s: float = 30.0) -> None:
        """Send ``home`` and wait until homed and not busy (moves the arm)."""
        self._check_open()
        self._state_command(
            "home",
            lambda: self._op is not None and self._op[2] and not self._op[3],
            timeout_s,
            "homed and not busy",
        )
        self._snapshot()
        self._resync()

    def disable(self, timeout_s: float = 5.0) -> None:
        """Send ``disable`` and wait for DISABLED; the backend stops commanding."""
        self._check_open()
        self._engaged = False
        self._state_command(
            "disable",
            lambda: self._op is not None and self._op[1] == "DISABLED",
            timeout_s,
            "DISABLED",
        )

    def _ready(self) -> bool:
        return self._op is not None and self._op[1] == "ENABLED" and self._op[2]

    def _require_ready(self) -> None:
        self._check_open()
        if self._engaged:
            if not self._ready():
                state, homed, _ = self.operating_state
                self._engaged = False
                raise RobotError(
                    f"{self.ns}: the arm reported {state} (homed: {homed}) while "
                    "being commanded: stopped, nothing more is sent"
                )
            return
        if not self._wait(self._ready, self.ready_timeout_s):
            state, homed, _ = self.operating_state
            raise RobotError(
                f"{self.ns}: servo refused, the arm is {state} (homed: {homed}) "
                f"after {self.ready_timeout_s:g} s; enable and home it first "
                "(enable=True, or the dVRK console)"
            )
        self._engaged = True
        self._resync()

    # -- commands -----------------------------------------------------------------

    def servo_jp(self, q: ArrayLike) -> IKResult:
        self._require_ready()
        self._mode = "jp"
        return super().servo_jp(q)

    def servo_cp(self, pose: ArrayLike) -> IKResult:
        self._require_ready()
        self._mode = "cp"
        return super().servo_cp(pose)

    def move_cp(self, pose: ArrayLike, duration_s: float | None = None) -> IKResult:
        self._require_ready()
        self._mode = "cp"
        return super().move_cp(pose, duration_s)

    def jaw_servo_jp(self, angle: float) -> float:
        self._require_ready()
        return super().jaw_servo_jp(angle)

    def _advance(self, dt: float) -> float:
        self._require_ready()
        t0 = time.monotonic()
        if t0 - self.last_fresh_s > self.silence_s:
            self._hold(t0)
            self._wait(lambda: time.monotonic() - self.last_fresh_s <= self.silence_s, dt)
            if time.monotonic() - self.last_fresh_s <= self.silence_s:
                log.warning(
                    "%s: measured_cp back after %.1f ms: resuming",
                    self.ns,
                    1e3 * (time.monotonic() - self.hold_started_s),
                )
                self.holding = False
                self._snapshot()
                self._resync(goal=False)
            return dt
        self._update_setpoint(dt)  # the per-period rate limit, before sending
        sp = self._setpoint.copy()
        wire = pose_to_wire(forward(sp)) if self._mode == "cp" else sp
        # The 30 ms rule is checked again right before sending (the work above may
        # have been preempted); last_sent_s is that instant.
        now = time.monotonic()
        if now - self.last_fresh_s > self.silence_s:
            self._hold(now)
            return dt
        stamp = self.t.now()
        if self._mode == "cp":
            self._pub_servo_cp(stamp, wire)
        else:
            self._pub_servo_jp(stamp, WIRE_JOINT_NAMES, wire)
        if self._jaw_setpoint != self._jaw_sent:
            self._pub_jaw(stamp, (JAW_NAME,), np.array([self._jaw_setpoint]))
            self._jaw_sent = self._jaw_setpoint
        self.last_sent_s = now

        # An arm that echoes commands in setpoint_js (the served simulator, a dVRK in
        # servo_jp) is waited for up to silence_s; otherwise 1.5 dt, then its latest state.
        echo_wait = self.silence_s if self._echo_misses < 3 else 1.5 * dt
        echoed = [False]

        def answered() -> bool:
            cp, js, spm = self._cp, self._js, self._sp
            if cp is None or js is None or cp[0] <= stamp or js[0] < cp[0]:
                return time.monotonic() - self.last_fresh_s > self.silence_s
            echoed[0] = (
                spm is not None and spm[0] >= cp[0] and float(np.abs(spm[1] - sp).max()) < 1e-5
            )
            return echoed[0] or time.monotonic() - self.last_sent_s > echo_wait

        self._wait(
            answered,
            self.lost_s,
            lambda: min(self.last_fresh_s + self.silence_s, self.last_sent_s + echo_wait),
        )
        self._echo_misses = 0 if echoed[0] else min(self._echo_misses + 1, 3)
        if time.monotonic() - self.last_fresh_s > self.silence_s:
            self._hold(time.monotonic())
        else:
            self._snapshot()
        return dt

    def _hold(self, now: float) -> None:
        if not self.holding:
            self.holding = True
            self.holds += 1
            self.hold_started_s = now
            log.warning(
                "%s: no measured_cp for %.1f ms: holding, sending nothing",
                self.ns,
                1e3 * (now - self.last_fresh_s),
            )
        elif now - self.last_fresh_s > self.lost_s:
            raise RobotError(
                f"{self.ns}: arm silent for {now - self.last_fresh_s:.2f} s "
                f"(holding since {1e3 * (self.hold_started_s - self.last_fresh_s):.1f}"
                " ms after its last measured_cp): stopped"
            )

    # -- reads and reset ----------------------------------------------------------

    def _read_q(self) -> FloatArray:
        return self._snap_q

    def _read_jaw(self) -> float:
        return float(self._jaw)

    def measured_cp(self) -> FloatArray:
        """(4, 4) the arm's ``measured_cp``, converted to cosurg's tip [m]."""
        self._check_open()
        return self._snap_T.copy()

    def _teleport(self, q: FloatArray, jaw: float) -> None:
        """A real arm cannot teleport: ``move_jp`` to ``q`` and wait until it is there."""
        self._require_ready()
        stamp = self.t.now()
        self._pub_move_jp(stamp, WIRE_JOINT_NAMES, q)
        self._pub_jaw(stamp, (JAW_NAME,), np.array([jaw]))
        self._jaw_sent = jaw

        def there() -> bool:
            js, op = self._js, self._op
            return (
                js is not None
                and js[0] > stamp
                and op is not None
                and not op[3]
                and float(np.abs(js[1] - q).max()) < 1e-7
            )

        if not self._wait(there, self.move_timeout_s):
            raise RobotError(
                f"{self.ns}: move_jp to {q.tolist()} not finished after {self.move_timeout_s:g} s"
            )
        self._wait(
            lambda: self._cp is not None and self._js is not None and self._cp[0] >= self._js[0],
            0.1,
        )
        self._snapshot()
        self.holding = False
        self._goal[:] = q  # _require_ready may have re-synced to where the arm was
        self._setpoint[:] = q

    def _close(self) -> None:
        self.t.close()
