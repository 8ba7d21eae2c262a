"""Drive a CRTK arm with the dVRK's own crtk_python_client (README: "The real dVRK")."""

import sys
import time

import crtk
import numpy
import PyKDL

ral = crtk.ral("cosurg_stock_client", sys.argv[1] if len(sys.argv) > 1 else "PSM1")
arm = type("Arm", (), {})()
utils = crtk.utils(arm, ral)
for feature in ("operating_state", "measured_js", "measured_cp", "servo_cp", "move_jp", "move_cp"):
    getattr(utils, "add_" + feature)()
ral.check_connections()
assert arm.enable(5) and arm.home(20), arm.operating_state()
cp = arm.measured_cp(wait_timeout=1)[0]
print("homed at", list(cp.p))
for k in range(1, 101):  # servo_cp: 5 mm along x in 1 s
    goal = PyKDL.Frame(cp)
    goal.p[0] += 5e-5 * k
    arm.servo_cp(goal)
    time.sleep(0.01)
time.sleep(0.1)
print("servo_cp moved x by", arm.measured_cp()[0].p[0] - cp.p[0])
assert arm.move_jp(numpy.array([0.2, -0.1, 0.12, 0.1, 0.0, 0.0])).wait(timeout=10)
print("move_jp reached", arm.measured_jp()[0].tolist())
assert arm.move_cp(cp).wait(timeout=10)
print("move_cp back within", (arm.measured_cp()[0].p - cp.p).Norm())
