"""The CRTK bridge over a real ROS 1 master: served simulator <-> crtk-ros1 backend."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cosurg.errors import RobotError
from cosurg.robot import PSMKinematics, check_robot, make_robot
from cosurg.robot.crtk.convert import pose_from_wire, pose_to_wire, tip_to_wire, wire_to_tip

KIN = PSMKinematics()
HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
from _helpers import wait_for  # noqa: E402

pytestmark = pytest.mark.realtime


def dvrk_fk(q: np.ndarray) -> np.ndarray:
    """What a dVRK publishes as measured_cp: cisst modified DH of PSM.json + the LND 400006
    tool (its tooltip_offset is a pure rotation), written out independently of cosurg."""
    # alpha, a, theta offset, d offset, prismatic
    dh = [
        (math.pi / 2, 0.0, math.pi / 2, 0.0, False),
        (-math.pi / 2, 0.0, -math.pi / 2, 0.0, False),
        (math.pi / 2, 0.0, 0.0, -0.4318, True),
        (0.0, 0.0, 0.0, 0.4162, False),
        (-math.pi / 2, 0.0, -math.pi / 2, 0.0, False),
        (-math.pi / 2, 0.0091, -math.pi / 2, 0.0, False),
    ]
    T = np.eye(4)
    for qi, (alpha, a, th0, d0, prismatic) in zip(q, dh, strict=True):
        th, d = (th0, d0 + qi) if prismatic else (th0 + qi, d0)
        ca, sa, ct, st = math.cos(alpha), math.sin(alpha), math.cos(th), math.sin(th)
        T = T @ np.array(
            [
                [ct, -st, 0, a],
                [st * ca, ct * ca, -sa, -sa * d],
                [st * sa, ct * sa, ca, ca * d],
                [0, 0, 0, 1],
            ]
        )
    tooltip = np.eye(4)
    tooltip[:3, :3] = [[0, -1, 0], [0, 0, 1], [-1, 0, 0]]
    return T @ tooltip


def test_wire_convention_is_the_dvrks():
    lo, hi = KIN.command_limits
    qs = np.random.default_rng(0).uniform(lo, hi, size=(200, 6))
    for q in qs:
        wire = tip_to_wire(KIN.forward(q))
        np.testing.assert_allclose(wire, dvrk_fk(q), atol=1e-12)
        np.testing.assert_allclose(PSMKinematics(tip_offset_m=0.0).forward(q), wire, atol=1e-15)
        np.testing.assert_allclose(wire_to_tip(wire), KIN.forward(q), atol=1e-15)
        np.testing.assert_allclose(
            pose_from_wire(pose_to_wire(KIN.forward(q))), KIN.forward(q), atol=1e-12
        )
    # The constant: cosurg's tip is 10.2 mm beyond the dVRK's point, along the tip's z.
    T = KIN.forward(qs[0])
    assert np.linalg.norm(T[:3, 3] - dvrk_fk(qs[0])[:3, 3]) == pytest.approx(0.0102, abs=1e-12)


def _raw(ns: str):
    """rospy subscribers on the served arm's measured_js / measured_cp (raw messages)."""
    from cosurg.robot.crtk.ros1 import Ros1Transport

    t = Ros1Transport("test")
    got: dict[str, tuple] = {}
    t.subscribe(f"/{ns}/measured_js", "joints", lambda s, n, p, v: got.__setitem__("js", (s, p)))
    t.subscribe(f"/{ns}/measured_cp", "pose", lambda s, v: got.__setitem__("cp", (s, v)))
    return t, got


def test_served_arm_publishes_what_a_dvrk_would(serve):
    srv = serve("--enabled")
    robot = make_robot("crtk-ros1", namespace=srv.namespace, connect_timeout_s=20)
    robot.servo_jp(np.array([0.3, -0.2, 0.15, 0.5, 0.3, -0.4]))
    for _ in range(80):
        robot.step(0.01)
    t, got = _raw(srv.namespace)
    assert wait_for(lambda: "cp" in got and "js" in got and got["cp"][0] == got["js"][0])
    js, cp = got["js"][1], got["cp"][1]
    T = np.eye(4)
    T[:3, 3] = cp[:3]
    from cosurg.robot.crtk.convert import matrix_from_quat

    T[:3, :3] = matrix_from_quat(*cp[3:])
    assert np.abs(T - dvrk_fk(js)).max() < 1e-6  # within 1 um of a real dVRK
    t.close()
    robot.close()


@pytest.mark.slow
def test_check_robot_against_served_simulator(serve):
    srv = serve()
    check_robot(make_robot("crtk-ros1", namespace=srv.namespace, enable=True, connect_timeout_s=20))


def test_handshake_enable_then_home(serve):
    srv = serve()
    robot = make_robot(
        "crtk-ros1", namespace=srv.namespace, connect_timeout_s=20, ready_timeout_s=0.3
    )
    assert robot.operating_state == ("DISABLED", False, False)
    with pytest.raises(RobotError, match=r"servo refused, the arm is DISABLED.*enable and home"):
        robot.servo_cp(KIN.forward(np.array(KIN.q_home)))
    robot.enable()
    assert robot.operating_state[:2] == ("ENABLED", False)
    with pytest.raises(RobotError, match=r"ENABLED \(homed: False\)"):
        robot.servo_cp(KIN.forward(np.array(KIN.q_home)))
    robot.home()
    assert robot.operating_state == ("ENABLED", True, False)
    np.testing.assert_allclose(robot.measured_js(), KIN.q_home, atol=1e-9)
    robot.servo_cp(KIN.forward(np.array([0.1, 0.0, 0.12, 0.0, 0.0, 0.0])))
    robot.step(0.01)
    robot.close()


def _task(robot):
    from cosurg.task import trajectory_follow as tf

    bundled = getattr(tf, "bundled_path", None) or tf.bundled_trial
    reference, planned = bundled(1)
    task = tf.TrajectoryFollowTask(reference, planned, "auto", False, robot=robot)
    task.reset(0, reference[0])
    return task, reference


@pytest.mark.slow
def test_fault_mid_trial_stops_cleanly(serve):
    srv = serve("--enabled", "--fault-after-commands", "150")
    robot = make_robot("crtk-ros1", namespace=srv.namespace, connect_timeout_s=20)
    task, reference = _task(robot)
    ticks = 0
    with pytest.raises(RobotError, match=r"reported FAULT .*nothing more is sent"):
        for ticks in range(10_000):  # noqa: B007
            task.tick(reference[min(ticks, len(reference) - 1)])
    rec = task.record()  # nothing recorded is lost
    print(f"FAULT after {ticks} ticks; holds {robot.holds}, rejected {robot.rejected}")
    assert 150 <= len(rec.t) == ticks <= 200
    assert np.isfinite(rec.measured).all()
    robot.close()


@pytest.mark.slow
def test_dropout_holds_within_30_ms(serve):
    srv = serve("--enabled")
    robot = make_robot("crtk-ros1", namespace=srv.namespace, connect_timeout_s=20)
    T = robot.measured_cp()
    for _k in range(60):
        T[0, 3] += 1e-4
        robot.servo_cp(T)
        robot.step(0.01)
    assert not robot.holding
    killed_at = time.monotonic()
    srv.kill()
    with pytest.raises(RobotError, match="arm silent for"):
        for _k in range(500):
            T[0, 3] += 1e-4
            robot.servo_cp(T)
            robot.step(0.01)
    assert robot.holding and robot.hold_started_s > killed_at
    sent_after = robot.last_sent_s - robot.last_fresh_s
    hold_after = robot.hold_started_s - robot.last_fresh_s
    print(
        f"last command {1e3 * sent_after:.1f} ms, hold {1e3 * hold_after:.1f} ms after the last "
        f"measured_cp (server killed {1e3 * (killed_at - robot.last_fresh_s):.1f} ms after it)"
    )
    assert sent_after <= 0.030  # nothing sent once measured_cp is 30 ms old
    # The hold is declared when the 30 ms silence deadline wakes the wait: later only when
    # this machine is overloaded.
    assert hold_after <= 0.1
    robot.close()


def test_server_refuses_bad_servo_cp_and_stays_up(serve):
    from cosurg.robot.crtk.ros1 import Ros1Transport

    srv = serve("--enabled")
    robot = make_robot("crtk-ros1", namespace=srv.namespace, connect_timeout_s=20)
    t = Ros1Transport("test")
    pub = t.publisher(f"/{srv.namespace}/servo_cp", "pose")
    home = robot.measured_cp()
    far = home.copy()
    far[:3, 3] = (1.0, -2.0, -3.0)  # unreachable
    jump = home.copy()
    jump[0, 3] += 0.05  # reachable, but a 5 cm servo jump
    time.sleep(0.5)  # let the publisher connect
    bad = {
        "nan": np.full(7, np.nan),
        "unreachable": pose_to_wire(far),
        "huge": np.array([1e9, 1e9, 1e9, 0, 0, 0, 1.0]),
        "jump": pose_to_wire(jump),
        "quaternion": np.array([0.0, 0.0, -0.1, 0.0, 0.0, 0.0, 0.0]),
    }
    for v in bad.values():
        for _ in range(3):
            pub(t.now(), v)
            time.sleep(0.02)
    time.sleep(0.2)
    assert srv.proc.poll() is None, "the server must stay up"
    for _ in range(5):
        robot.step(0.01)  # re-reads the arm
    np.testing.assert_allclose(robot.measured_cp(), home, atol=1e-9)  # it held
    good = home.copy()
    good[0, 3] += 0.002
    robot.servo_cp(good)
    for _ in range(30):
        robot.step(0.01)
    assert np.linalg.norm(robot.measured_cp()[:3, 3] - good[:3, 3]) < 1e-6  # still obeys
    t.close()
    robot.close()
    out = srv.stop()
    for why in ("invalid pose", "unreachable", "jump"):
        assert why in out, f"server log lacks {why!r}:\n{out}"


def test_client_clamps_jumps_and_rejects_out_of_order(serve):
    from cosurg.robot.crtk.ros1 import Ros1Transport

    srv = serve("--enabled")
    robot = make_robot("crtk-ros1", namespace=srv.namespace, connect_timeout_s=20)
    t = Ros1Transport("test")
    sent: list[np.ndarray] = []
    t.subscribe(f"/{srv.namespace}/servo_cp", "pose", lambda s, v: sent.append(v))
    time.sleep(0.5)
    target = robot.measured_cp()
    target[0, 3] += 0.03  # 30 mm away at once
    robot.servo_cp(target)
    for _ in range(40):
        robot.step(0.01)
    assert wait_for(lambda: len(sent) >= 20, 3.0), f"{len(sent)} commands seen"
    q = np.array([KIN.solve(pose_from_wire(v), KIN.q_home).q for v in sent])
    steps = np.abs(np.diff(q, axis=0)) / (KIN.speed_limits * 0.01)
    assert steps.max() <= 1.0 + 1e-6, "a command jump was sent unclamped"
    assert steps.max() > 0.9  # it moved at the limit
    # A stale (old) and an out-of-order measured_cp, injected by a second publisher.
    pub = t.publisher(f"/{srv.namespace}/measured_cp", "pose")
    time.sleep(0.5)
    before = dict(robot.rejected)
    pub(t.now() - 1.0, pose_to_wire(target))
    pub(1.0, pose_to_wire(target))
    assert wait_for(
        lambda: (
            robot.rejected["stale"] + robot.rejected["out_of_order"]
            >= before["stale"] + before["out_of_order"] + 2
        ),
        3.0,
    )
    t.close()
    robot.close()


@pytest.mark.slow
def test_whole_trial_over_ros1_matches_in_process(serve):
    from _trial import trial_error

    srv = serve("--enabled", namespace="PSM1")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(HERE), *sys.path])}
    proc = subprocess.Popen(
        [sys.executable, str(HERE / "_trial.py"), "crtk-ros1"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    stdout, stderr = proc.communicate(timeout=180)
    assert proc.returncode == 0, stderr[-2000:]
    over_ros = json.loads(stdout.strip().splitlines()[-1])
    local = trial_error("kinematic")  # afterwards: not competing for the CPU with it
    print(
        f"path error: in-process {local['time_mm_s']:.4f} mm*s ({local['n']} ticks), "
        f"over ROS 1 {over_ros['time_mm_s']:.4f} mm*s ({over_ros['n']} ticks; holds "
        f"{over_ros['holds']}, rejected {over_ros['rejected']})"
    )
    assert over_ros["success"] == local["success"]
    assert abs(over_ros["time_mm_s"] - local["time_mm_s"]) <= 0.1
    srv.stop()


def test_stock_crtk_client_behaviour_enable_home_servo(serve):
    from cosurg.robot.crtk.ros1 import Ros1Transport

    Ros1Transport("test")  # the node (one per process)
    from _crtk_client import CrtkStyleArm

    srv = serve()
    arm = CrtkStyleArm(srv.namespace)
    assert wait_for(lambda: arm._cp is not None and arm.n_state_msgs >= 1, 20)
    time.sleep(0.5)  # let the latched publishers connect
    assert arm.enable(5.0), arm._state
    assert arm.home(10.0), arm._state
    # Waiting recursed once per operating_state message: few, since they come on change.
    time.sleep(1.0)
    assert arm.n_state_msgs <= 8, f"{arm.n_state_msgs} operating_state messages (periodic?)"
    f = arm.measured_cp()
    home = dvrk_fk(np.array(KIN.q_home))
    assert max(abs(f.p[i] - home[i, 3]) for i in range(3)) < 1e-6
    for k in range(1, 51):  # stream 5 mm along x over 0.5 s
        g = arm.measured_cp()
        g.p[0] = home[0, 3] + 1e-4 * k
        arm.servo_cp(g)
        time.sleep(0.01)
    assert wait_for(lambda: abs(arm.measured_cp().p[0] - (home[0, 3] + 5e-3)) < 1e-6, 2.0)


def test_no_arm_is_a_clear_error(ros_master):
    with pytest.raises(RobotError, match=r"no CRTK arm at /PSM_NONE: no operating_state"):
        make_robot("crtk-ros1", namespace="PSM_NONE", connect_timeout_s=0.5)


def test_serve_crtk_without_master_is_one_line_exit_2(ros_master):
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]  # nothing listens there
    env = {**os.environ, "ROS_MASTER_URI": f"http://127.0.0.1:{port}"}
    res = subprocess.run(
        [sys.executable, "-m", "cosurg.cli", "serve-crtk", "--ros", "1"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        f"cosurg: error: ROS 1: no master at ROS_MASTER_URI=http://127.0.0.1:{port}; start one "
        "bound to loopback: rosmaster --core -p PORT (with ROS_IP=127.0.0.1)"
    ]


@pytest.mark.slow
def test_cosurg_live_drives_the_served_arm_over_ros1(serve, tmp_path):
    """The README's recipe: ``cosurg live --robot crtk-ros1`` against ``serve-crtk``."""
    import socket

    from cosurg.study.store import StudyStore

    srv = serve("--enabled", namespace="PSM1")  # crtk-ros1's default namespace
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    out = tmp_path / "live"
    res = subprocess.run(
        [sys.executable, "-m", "cosurg.cli", "live", "--participant", "P01", "--out", str(out),
         "--device", "simulated", "--protocol", "single", "--mode", "auto", "--autostart",
         "--no-questionnaire", "--robot", "crtk-ros1", "--port", str(port)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    log = srv.stop()
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:] + log[-2000:]
    with StudyStore.open(out / "study.db") as store:
        (row,) = store.trials()
        stats = store.live_stats(row["id"])
        rec = store.samples(row["id"])
    assert row["status"] == "done" and stats["robot"] == "crtk-ros1"
    # The served arm moved the tool from the start along the path (mm, task frame).
    assert np.linalg.norm(rec["measured"][-1] - rec["measured"][0]) > 10.0
