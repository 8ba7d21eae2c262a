"""02 - From the learned policy to a planned path and its potential field (Sec. II-B).

Rolls the greedy policy out, smooths the cell path (kernel [0.25, 0.5, 0.25] and a
cubic spline), then follows the potential field of eq. (6)-(8) from a point 10 mm
off the path back onto it and on to the target.

    python examples/02_plan_and_potential_field.py
"""

import numpy as np

from cosurg.demos import load_demo
from cosurg.lfd import learn
from cosurg.planning import PotentialField, compare_smoothing, plan_path

demo = load_demo("bundled:2")
plan = plan_path(learn(demo.positions).policy, demo.start, demo.target)
cmp = compare_smoothing(plan.raw_mm)
print(
    f"{len(plan.raw_mm)} cells -> {len(plan.smooth_mm)} points at 0.25 mm; min curvature "
    f"radius [mm]: linear {cmp.linear_mm:.2f}, cubic {cmp.cubic_mm:.2f}, "
    f"convolution + cubic {cmp.conv_cubic_mm:.2f}"
)

field = PotentialField(plan.smooth_mm)
p = plan.smooth_mm[len(plan.smooth_mm) // 3] + np.array([0.0, 0.0, 10.0])
steps = 0
while np.linalg.norm(p - field.target) > 1e-9 and steps < 2000:
    p = field.step(p)
    steps += 1
print(f"from 10 mm off the path: at the target after {steps} steps of 0.25 mm")
