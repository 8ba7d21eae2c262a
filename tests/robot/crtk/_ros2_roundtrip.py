"""The ROS 2 round trip, run confined (see test_ros2.py): serve-crtk --ros 2 + crtk-ros2.

Prints one JSON line: the tip error of a servo_cp path against an in-process kinematic
PSM, and whether check_robot passed.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np

from cosurg.robot import PSMKinematics, check_robot, make_robot

KIN = PSMKinematics()


def main() -> int:
    ns = "PSM2"
    srv = subprocess.Popen(
        [sys.executable, "-m", "cosurg.robot.crtk.server", "--ros", "2", "--namespace", ns],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        robot = make_robot("crtk-ros2", namespace=ns, enable=True, connect_timeout_s=30)
        local = make_robot("kinematic")
        home = KIN.forward(np.array([0.0, 0.0, 0.11, 0.0, 0.0, 0.0]))
        q0 = KIN.inverse(home)
        robot.reset(q0)
        local.reset(q0)
        gap = 0.0
        speed = 2 * np.pi * 0.015 / 1.49  # m/s along the circle
        t0 = time.monotonic()
        for k in range(150):  # a 30 mm circle over 1.5 s
            a = 2 * np.pi * k / 149
            T = home.copy()
            T[0, 3] += 0.015 * (1 - np.cos(a))
            T[1, 3] += 0.015 * np.sin(a)
            robot.servo_cp(T)
            local.servo_cp(T)
            robot.step(0.01)
            local.step(0.01)
            gap = max(
                gap, float(np.linalg.norm(robot.measured_cp()[:3, 3] - local.measured_cp()[:3, 3]))
            )
        wall = time.monotonic() - t0
        holds = robot.holds
        for _ in range(50):  # then both settle at the last pose
            robot.step(0.01)
            local.step(0.01)
        end_gap = float(np.linalg.norm(robot.measured_cp()[:3, 3] - local.measured_cp()[:3, 3]))
        stats = {"holds": holds, "rejected": robot.rejected}
        check_robot(robot)
        print(
            json.dumps(
                {
                    "gap_m": gap,
                    "end_gap_m": end_gap,
                    "step_m": speed * 0.01,
                    "wall_s": wall,
                    "check_robot": True,
                    **stats,
                }
            )
        )
        return 0
    finally:
        srv.terminate()
        out, _ = srv.communicate(timeout=10)
        print(out[-3000:], file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
