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
step_mm = env.unwrapped.max_hand_step_mm  # hand motion at |action| = 1 [mm per period]
for _ in range(3000):
    tool = info["tool_mm"]
    i = int(np.argmin(np.linalg.norm(reference - tool, axis=1)))
    aim = reference[min(i + 25, len(reference) - 1)]
    action = np.clip(aim - tool, -0.15, 0.15) / step_mm  # <= 15 mm/s per axis
    obs, reward, terminated, truncated, info = env.step(action.astype(np.float32))
    if terminated or truncated:
        break
print(
    f"{'reached the target' if terminated else 'time limit'} after {info['t_s']:.2f} s; "
    f"alpha {info['alpha']:.2f}, distance to path {info['distance_to_path_mm']:.2f} mm"
)
