"""``cosurg serve-crtk``: the simulated PSM (kinematic or MuJoCo) served as a CRTK arm.

Any CRTK client (the dVRK's Python client, its teleoperation, a lab's scripts)
drives it as it would a dVRK 2.x PSM, under ``/<namespace>/``:

* published every period (default 10 ms): ``measured_js``, ``setpoint_js``,
  ``measured_cp``, ``local/measured_cp``, ``setpoint_cp``, ``measured_cv``,
  ``jaw/measured_js``, ``jaw/setpoint_js``;
* published on change, latched (as the dVRK does): ``operating_state``
  (DISABLED / ENABLED / PAUSED / FAULT, ``is_homed``, ``is_busy``);
* obeyed: ``state_command`` (enable, disable, home, unhome, pause, resume),
  ``servo_cp``, ``servo_jp``, ``move_cp``, ``move_jp`` (interpolated; ``is_busy``
  while moving), ``jaw/servo_jp`` and ``jaw/move_jp``.

Poses on the wire follow the dVRK's tip convention (:mod:`cosurg.robot.crtk.convert`),
so the server publishes what a real dVRK would for the same joints. The arm
starts DISABLED and not homed, like a dVRK. Commands go through the simulated
backend's joint limits, speed limits and RCM safe distance; on top, the server
*refuses* (holds, and logs why) a servo command that is non-finite, unreachable,
beyond the command limits, or a jump larger than :data:`MAX_SERVO_JUMP_S` of
motion at the speed limits (use ``move_cp``/``move_jp`` for large motions).
It never crashes on a bad message.
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from collections import deque
from typing import Any

import numpy as np

from cosurg.errors import RobotError
from cosurg.robot.base import RobotBackend
from cosurg.robot.crtk.convert import (
    JAW_NAME,
    WIRE_JOINT_NAMES,
    pose_from_wire,
    pose_to_wire,
    twist_to_wire,
)
from cosurg.robot.crtk.transport import Transport
from cosurg.robot.psm import N_JOINTS, forward, jacobian

log = logging.getLogger("cosurg.crtk.server")

#: A servo command may move the joints by at most this many seconds at the speed limits.
MAX_SERVO_JUMP_S = 0.1
STATES = ("DISABLED", "ENABLED", "PAUSED", "FAULT")


class CRTKServer:
    """A simulated PSM behind CRTK topics.

    Args:
        transport: the ROS node (:mod:`~cosurg.robot.crtk.ros1` / ``ros2``).
        robot: the simulated backend (stepped here, closed by :meth:`close`).
        namespace: the arm's name, e.g. ``"PSM1"``.
        rate_hz: simulation and publishing rate [Hz].
        fault_after_commands: simulate an arm FAULT after this many accepted
            servo commands (for testing a client's error handling); None: never.
        enabled: start ENABLED and homed instead of DISABLED.
    """

    def __init__(
        self,
        transport: Transport,
        robot: RobotBackend,
        namespace: str = "PSM1",
        rate_hz: float = 100.0,
        fault_after_commands: int | None = None,
        enabled: bool = False,
    ) -> None:
        if not (math.isfinite(rate_hz) and 1.0 <= rate_hz <= 5000.0):
            raise RobotError(f"serve-crtk --rate-hz: expected 1..5000, got {rate_hz}")
        self.t = transport
        self.robot = robot
        self.ns = "/" + namespace.strip("/")
        self.period_s = 1.0 / rate_hz
        self.fault_after = fault_after_commands
        self.state = "ENABLED" if enabled else "DISABLED"
        self.homed = bool(enabled)
        self.busy = False
        self.accepted = 0
        self.refused: dict[str, int] = {}
        self._homing = False
        self._jmove: tuple[np.ndarray, np.ndarray, float, float] | None = None
        self._queue: deque[tuple[str, tuple[Any, ...]]] = deque()
        self._stop = threading.Event()
        self._last_log: dict[str, float] = {}
        self._q_prev = robot.measured_js()
        kin = robot.kinematics
        self._lo, self._hi = kin.command_limits
        self._vmax = kin.speed_limits
        p = self.t.publisher
        ns = self.ns
        self._pub = {
            "measured_js": p(f"{ns}/measured_js", "joints"),
            "setpoint_js": p(f"{ns}/setpoint_js", "joints"),
            "measured_cp": p(f"{ns}/measured_cp", "pose"),
            "local/measured_cp": p(f"{ns}/local/measured_cp", "pose"),
            "setpoint_cp": p(f"{ns}/setpoint_cp", "pose"),
            "measured_cv": p(f"{ns}/measured_cv", "twist"),
            "jaw/measured_js": p(f"{ns}/jaw/measured_js", "joints"),
            "jaw/setpoint_js": p(f"{ns}/jaw/setpoint_js", "joints"),
            "operating_state": p(f"{ns}/operating_state", "state", latched=True),
        }
        for topic, kind in (
            ("state_command", "string"),
            ("servo_cp", "pose"),
            ("move_cp", "pose"),
            ("servo_jp", "joints"),
            ("move_jp", "joints"),
            ("jaw/servo_jp", "joints"),
            ("jaw/move_jp", "joints"),
        ):
            self.t.subscribe(f"{ns}/{topic}", kind, self._enqueue(topic))
        self._publish_state()

    # -- inputs (transport threads) -------------------------------------------------

    def _enqueue(self, topic: str) -> Any:
        def cb(stamp: float, *payload: Any) -> None:
            self._queue.append((topic, payload))

        return cb

    def _refuse(self, topic: str, why: str) -> None:
        self.refused[why.split(":")[0]] = self.refused.get(why.split(":")[0], 0) + 1
        now = time.monotonic()
        key = f"{topic}:{why.split(':')[0]}"
        if now - self._last_log.get(key, -math.inf) >= 1.0:  # at most once a second each
            self._last_log[key] = now
            log.warning("%s/%s refused (holding): %s", self.ns, topic, why)

    def _handle(self, topic: str, payload: tuple[Any, ...]) -> None:
        if topic == "state_command":
            self._state_command(str(payload[0]))
            return
        if self.state != "ENABLED" or not self.homed:
            self._refuse(topic, f"arm is {self.state}, homed: {self.homed}")
            return
        robot = self.robot
        if topic in ("servo_cp", "move_cp"):
            try:
                T = pose_from_wire(payload[0])
            except RobotError as err:
                self._refuse(topic, f"invalid pose: {err}")
                return
            res = robot.kinematics.solve(T, robot.goal_js())
            if res.clamped:
                self._refuse(topic, f"unreachable: {res.reason}")
                return
            if topic == "move_cp":
                self._jmove = None
                robot.move_cp(T)
                self._set_busy(True)
                return
            q = res.q
        elif topic in ("servo_jp", "move_jp"):
            q = np.asarray(payload[1], dtype=np.float64)
            if q.shape != (N_JOINTS,) or not np.isfinite(q).all():
                self._refuse(topic, f"invalid joints: expected 6 finite values, got {q.tolist()}")
                return
            if np.any(q < self._lo) or np.any(q > self._hi):
                self._refuse(topic, f"beyond the joint limits: {q.tolist()}")
                return
            if topic == "move_jp":
                self._start_jmove(q)
                return
        else:  # jaw/servo_jp, jaw/move_jp
            a = np.asarray(payload[1], dtype=np.float64)
            if a.shape != (1,) or not np.isfinite(a).all():
                self._refuse(topic, f"invalid jaw: expected 1 finite value, got {a.tolist()}")
                return
            robot.jaw_servo_jp(float(a[0]))
            return
        jump = float(np.max(np.abs(q - robot.setpoint_js()) / self._vmax))
        if jump > MAX_SERVO_JUMP_S:
            self._refuse(
                topic,
                f"jump: {jump:.3f} s at the speed limits (> {MAX_SERVO_JUMP_S}"
                " s); use move_cp/move_jp for large motions",
            )
            return
        self._jmove = None
        if self.busy and not self._homing:
            self._set_busy(False)
        robot.servo_jp(q)
        self.accepted += 1
        if self.fault_after is not None and self.accepted >= self.fault_after:
            log.error("%s: simulated FAULT after %d servo commands", self.ns, self.accepted)
            self._hold()
            self.state = "FAULT"
            self._publish_state()

    def _state_command(self, cmd: str) -> None:
        old = (self.state, self.homed, self.busy)
        if cmd == "enable":
            self.state = "ENABLED"
        elif cmd == "disable":
            self._hold()
            self.state = "DISABLED"
        elif cmd == "pause" and self.state == "ENABLED":
            self._hold()
            self.state = "PAUSED"
        elif cmd == "resume" and self.state == "PAUSED":
            self.state = "ENABLED"
        elif cmd == "home" and self.state == "ENABLED":
            if not self.homed:
                self._homing = True
                self._start_jmove(np.asarray(self.robot.kinematics.q_home, dtype=np.float64))
        elif cmd == "unhome":
            self.homed = False
        else:
            self._refuse("state_command", f"{cmd!r} not valid in state {self.state}")
            return
        if (self.state, self.homed, self.busy) != old:
            self._publish_state()

    def _hold(self) -> None:
        self._jmove = None
        self.robot.servo_jp(self.robot.measured_js())
        self._homing = False
        self.busy = False

    def _start_jmove(self, q: np.ndarray) -> None:
        start = self.robot.setpoint_js()
        # Half the speed limits, with a cosine profile (peak speed pi/2 x mean).
        duration = float(np.max(np.abs(q - start) / (0.5 * self._vmax)))
        self._jmove = (start, q.copy(), max(duration, self.period_s), 0.0)
        self._set_busy(True)

    def _set_busy(self, busy: bool) -> None:
        if self.busy != busy:
            self.busy = busy
            self._publish_state()

    # -- the loop ------------------------------------------------------------------

    def _publish_state(self) -> None:
        self._pub["operating_state"](self.t.now(), self.state, self.homed, self.busy)

    def tick(self) -> None:
        """Apply the queued commands, step the simulation one period, publish.

        The measured and setpoint topics are stamped with the tick's start (when its
        commands were taken), and published before an ``operating_state`` change, so
        a client woken by "not busy" reads the final pose.
        """
        stamp = self.t.now()
        while self._queue:
            topic, payload = self._queue.popleft()
            try:
                self._handle(topic, payload)
            except Exception as err:  # noqa: BLE001 - a bad message never stops the arm
                self._refuse(topic, f"error: {type(err).__name__}: {err}")
        robot, dt = self.robot, self.period_s
        if self._jmove is not None:
            start, end, duration, elapsed = self._jmove
            elapsed += dt
            s = 1.0 if elapsed >= duration else 0.5 - 0.5 * math.cos(math.pi * elapsed / duration)
            robot.servo_jp(start + s * (end - start))
            self._jmove = None if s >= 1.0 else (start, end, duration, elapsed)
        robot.step(dt)
        self.publish(stamp)
        if self.busy and self._jmove is None and not robot.is_moving:
            if float(np.max(np.abs(robot.measured_js() - robot.goal_js()))) < 1e-6:
                if self._homing:
                    self._homing = False
                    self.homed = True
                self._set_busy(False)

    def publish(self, stamp: float) -> None:
        """Publish the measured and setpoint topics once, all stamped ``stamp`` [s]."""
        robot = self.robot
        q = robot.measured_js()
        qdot = (q - self._q_prev) / self.period_s
        self._q_prev = q
        sp = robot.setpoint_js()
        T = robot.measured_cp()
        cp = pose_to_wire(T)
        pub = self._pub
        empty = np.zeros(0)
        pub["measured_js"](stamp, WIRE_JOINT_NAMES, q, qdot)
        pub["setpoint_js"](stamp, WIRE_JOINT_NAMES, sp, empty)
        pub["measured_cp"](stamp, cp)
        pub["local/measured_cp"](stamp, cp)
        pub["setpoint_cp"](stamp, pose_to_wire(forward(sp)))
        pub["measured_cv"](stamp, twist_to_wire(jacobian(q) @ qdot, T))
        jaw = np.array([robot.jaw_measured_js()])
        pub["jaw/measured_js"](stamp, (JAW_NAME,), jaw, empty)
        pub["jaw/setpoint_js"](stamp, (JAW_NAME,), jaw, empty)

    def run(self, duration_s: float | None = None) -> None:
        """Tick at ``rate_hz`` until :meth:`stop` (or for ``duration_s``)."""
        period = self.period_s
        t_end = math.inf if duration_s is None else time.monotonic() + duration_s
        nxt = time.monotonic()
        log.info(
            "%s: serving at %.0f Hz (%s backend), state %s",
            self.ns,
            1.0 / period,
            self.robot.name,
            self.state,
        )
        while not self._stop.is_set() and time.monotonic() < t_end:
            start = time.monotonic()
            self.tick()
            # Ticks start >= one period apart (a late one is not caught up by a burst),
            # so between two stamps the arm moves at most what the speed limits allow.
            nxt = max(nxt + period, start + period)
            delay = nxt - time.monotonic()
            if delay > 0.0:
                self._stop.wait(delay)

    def stop(self) -> None:
        """Make :meth:`run` return."""
        self._stop.set()

    def close(self) -> None:
        """Stop, drop the topics and close the simulated robot. Idempotent."""
        self.stop()
        self.t.close()
        self.robot.close()


def serve(
    ros: int,
    namespace: str = "PSM1",
    backend: str = "kinematic",
    rate_hz: float = 100.0,
    fault_after_commands: int | None = None,
    enabled: bool = False,
    duration_s: float | None = None,
) -> None:
    """Serve ``backend`` as a CRTK arm over ROS ``ros`` (1 or 2) until interrupted."""
    from cosurg.robot.registry import make_robot

    if backend not in ("kinematic", "mujoco"):
        raise RobotError(f"serve-crtk --backend: expected kinematic or mujoco, got {backend!r}")
    node = f"cosurg_serve_{namespace.strip('/').lower()}"
    transport: Transport
    if ros == 1:
        from cosurg.robot.crtk.ros1 import Ros1Transport

        transport = Ros1Transport(node)
    elif ros == 2:
        from cosurg.robot.crtk.ros2 import Ros2Transport

        transport = Ros2Transport(node)
    else:
        raise RobotError(f"serve-crtk --ros: expected 1 or 2, got {ros!r}")
    server = CRTKServer(
        transport, make_robot(backend), namespace, rate_hz, fault_after_commands, enabled
    )
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: server.stop())
    try:
        server.run(duration_s)
    except KeyboardInterrupt:
        pass
    finally:
        server.close()


def add_arguments(p: Any) -> None:
    """The ``serve-crtk`` options (shared by the ``cosurg`` CLI and ``python -m``)."""
    p.add_argument("--ros", type=int, choices=(1, 2), default=1, help="ROS version (default 1)")
    p.add_argument("--namespace", default="PSM1", help="arm namespace (default PSM1)")
    p.add_argument("--backend", choices=("kinematic", "mujoco"), default="kinematic")
    p.add_argument("--rate-hz", type=float, default=100.0, help="publishing rate (default 100)")
    p.add_argument("--enabled", action="store_true", help="start ENABLED and homed")
    p.add_argument(
        "--fault-after-commands",
        type=int,
        default=None,
        metavar="N",
        help="simulate an arm FAULT after N servo commands (tests)",
    )
    p.add_argument("--duration-s", type=float, default=None, help="stop after this long")


def run_from_args(args: Any) -> int:
    """Serve with parsed :func:`add_arguments` options; logs to stderr."""
    # Our own handler: rospy reconfigures the root logger when its node starts.
    handler = logging.StreamHandler()
    handler.setFormatter(logging.Formatter("%(asctime)s %(name)s: %(message)s"))
    root = logging.getLogger("cosurg")
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    root.propagate = False
    serve(
        args.ros,
        args.namespace,
        args.backend,
        args.rate_hz,
        args.fault_after_commands,
        args.enabled,
        args.duration_s,
    )
    return 0


if __name__ == "__main__":
    import argparse
    import sys

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    sys.exit(run_from_args(parser.parse_args()))
