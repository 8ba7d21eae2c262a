"""03 - The shared-control tick: LMS prediction, fuzzy dominance, blending (Sec. III).

Drives a SharedController in mode ``auto`` with a hand that follows a straight
path, then jumps 10 mm sideways (the paper's step disturbance). Prints alpha, the
rule set and the tool's distance to the path as the controller reacts.

    python examples/03_shared_control_tick.py
"""

import numpy as np

from cosurg.control import ArbitrationConfig, SharedControlConfig, SharedController
from cosurg.planning import PotentialField

path = np.linspace([10.0, 50.0, 35.0], [90.0, 50.0, 35.0], 321)  # 80 mm at 0.25 mm
ctrl = SharedController(
    PotentialField(path), SharedControlConfig(arbitration=ArbitrationConfig(mode="auto"))
)
hand = path[0].copy()
ctrl.reset(hand, hand)
for k in range(400):
    t = 0.01 * k
    hand = path[0] + np.array([15.0 * t, 0.0, 0.0])  # 15 mm/s along the path
    if t >= 2.0:
        hand = hand + np.array([0.0, 10.0, 0.0])  # the step disturbance
    tool = ctrl.step(hand, t)
    if k % 25 == 0 or 200 <= k < 206:
        print(
            f"t={t:4.2f} s  alpha={ctrl.alpha:.3f}  rules={ctrl.rule_set:<12} "
            f"off path {ctrl.d_mm:6.3f} mm"
        )
