"""04 - A trial of the trajectory-following task through Gymnasium (Sec. IV-B).

Makes ``cosurg/TrajectoryFollow-v0`` on bundled trial 1 with the step disturbance,
and plays a simple operator that aims a little ahead along the reference path.

    python examples/04_trial_in_gym_env.py
"""

import gymnasium as gym
import numpy as np

import cosurg  # noqa: F401  (registers the environment)

env = gym.make("cosurg/TrajectoryFollow-v0", path=1, disturbance=True, mode="auto")
obs, info = env.reset(seed=0)
reference = env.unwrapped.task.reference_path.points  # (M, 3) mm
hand = obs["tool_mm"].copy()
for _ in range(3000):
    i = int(np.argmin(np.linalg.norm(reference - obs["tool_mm"], axis=1)))
    aim = reference[min(i + 25, len(reference) - 1)]
    hand = hand + np.clip(aim - obs["tool_mm"], -0.15, 0.15)  # <= 15 mm/s per axis
    obs, reward, terminated, truncated, info = env.step(hand)
    if terminated or truncated:
        break
print(f"{'reached the target' if terminated else 'time limit'} after {info['t_s']:.2f} s; "
      f"alpha {info['alpha']:.2f}, distance to path {info['distance_to_path_mm']:.2f} mm")
