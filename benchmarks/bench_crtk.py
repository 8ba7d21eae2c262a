"""servo_cp -> measured_cp round-trip latency over loopback, ROS 1 and ROS 2, 100 Hz and 1 kHz.

A client streams ``servo_cp`` at the rate, each command 1 um further along x; the
served kinematic PSM (``serve-crtk``, same rate) applies it at its next tick and
publishes ``measured_cp``; the latency of a command is the time until the first
``measured_cp`` that reflects it arrives (so it includes up to one server period).

ROS 1: a real rosmaster in-process on a free 127.0.0.1 port. ROS 2: re-run in a
network namespace with only loopback (``unshare -n``), with the ROS 2 venv made by
``make ros`` (``.venv/ros2``), ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.

    python benchmarks/bench_crtk.py            # both
    python benchmarks/bench_crtk.py --ros 1    # one
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
STEP_M = 1e-6


def bench(ros: int, rate_hz: float, seconds: float) -> str:
    from cosurg.robot import PSMKinematics
    from cosurg.robot.crtk.convert import pose_to_wire

    ns = f"PSMB{int(rate_hz)}"
    srv = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cosurg.robot.crtk.server",
            "--ros",
            str(ros),
            "--namespace",
            ns,
            "--rate-hz",
            str(rate_hz),
            "--enabled",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        if ros == 1:
            from cosurg.robot.crtk.ros1 import Ros1Transport as T
        else:
            from cosurg.robot.crtk.ros2 import Ros2Transport as T  # type: ignore[assignment]
        t = T("bench")
        kin = PSMKinematics()
        home = kin.forward(np.array(kin.q_home))
        sent: dict[int, float] = {}
        lat: dict[int, float] = {}
        x0 = pose_to_wire(home)[0]

        def on_cp(stamp: float, v: np.ndarray) -> None:
            k = int(round((v[0] - x0) / STEP_M))
            if k in sent and k not in lat:
                lat[k] = time.perf_counter() - sent[k]

        t.subscribe(f"/{ns}/measured_cp", "pose", on_cp)
        pub = t.publisher(f"/{ns}/servo_cp", "pose")
        end = time.monotonic() + 30
        while t.subscribers(f"/{ns}/servo_cp") == 0 and time.monotonic() < end:
            time.sleep(0.05)
        time.sleep(1.0)
        period = 1.0 / rate_hz
        n = int(seconds * rate_hz)
        nxt = time.perf_counter()
        for k in range(1, n + 1):
            T_k = home.copy()
            T_k[0, 3] += k * STEP_M
            sent[k] = time.perf_counter()
            pub(t.now(), pose_to_wire(T_k))
            nxt += period
            d = nxt - time.perf_counter()
            if d > 0:
                time.sleep(d)
        time.sleep(0.5)
        t.close()
    finally:
        srv.terminate()
        srv.wait(timeout=10)
    got = np.array(list(lat.values())) * 1e3
    if len(got) == 0:
        return f"ROS {ros} {rate_hz:6.0f} Hz: no command came back"
    p50, p99 = np.percentile(got, [50, 99])
    return (
        f"ROS {ros} {rate_hz:6.0f} Hz: servo_cp -> measured_cp p50 {p50:6.2f} ms, "
        f"p99 {p99:6.2f} ms ({len(got)}/{n} commands seen; the rest were overtaken)"
    )


def run_ros1() -> None:
    sys.path.append("/usr/lib/python3/dist-packages")
    import rosmaster.master

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    os.environ.update(
        ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_IP="127.0.0.1", ROS_HOSTNAME="127.0.0.1"
    )
    master = rosmaster.master.Master(port)
    master.start()
    try:
        for rate, secs in ((100.0, 5.0), (1000.0, 3.0)):
            print(bench(1, rate, secs), flush=True)
    finally:
        master.stop()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ros", type=int, choices=(1, 2))
    args = p.parse_args()
    if args.ros == 2:
        for rate, secs in ((100.0, 5.0), (1000.0, 3.0)):
            print(bench(2, rate, secs), flush=True)
        return 0
    if args.ros in (None, 1):
        run_ros1()
    if args.ros is None:
        py = ROOT / ".venv" / "ros2" / "bin" / "python"
        if not py.exists() or shutil.which("unshare") is None:
            print("ROS 2: skipped (no .venv/ros2 from 'make ros', or no unshare)")
            return 0
        env = {k: v for k, v in os.environ.items() if not k.startswith(("ROS_", "_ROS_"))}
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        res = subprocess.run(
            ["unshare", "-n", "sh", "-c", f'ip link set lo up && exec "{py}" "{__file__}" --ros 2'],
            env=env,
            text=True,
            capture_output=True,
        )
        print(res.stdout.strip() or f"ROS 2: failed: {res.stderr.strip()[-500:]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
