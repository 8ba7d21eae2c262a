"""01 - Learn a path from one expert demonstration (Sec. II-A).

Loads bundled demonstration 1, discretises it on the 22^3 grid, runs MaxEnt Deep
IRL with the exact estimator and prints the evaluation of Sec. V-A.

    python examples/01_learn_from_demonstration.py
"""

from cosurg.demos import load_demo
from cosurg.lfd import learn

demo = load_demo("bundled:1")
print(f"demonstration: {len(demo.t)} samples, {demo.length_mm:.1f} mm, {demo.duration_s:.1f} s")

done = learn(demo.positions, algo="deep", seed=0)
s = done.summary
print(f"demo cells: {s.demo_cells}, greedy path reaches the target: {s.reached_target}")
print(f"demo match {s.demo_match:.2f}, success rate from 200 starts {s.success_rate:.1%}")
print(f"converged after {s.convergence_episode} of {s.updates} updates, {s.wall_s:.2f} s")
