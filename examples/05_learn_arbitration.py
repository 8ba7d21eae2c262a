"""05 - Learn the dominance factor with PPO and compare it with Table I's arbitration.

Trains Stable-Baselines3's PPO (default hyper-parameters) on ``cosurg/Arbitration-v0``,
exports the policy to ``.npz`` (evaluated with NumPy in the control tick, no torch),
and runs the modes ``none``, ``simple``, ``auto`` and ``learned:FILE`` on the same
held-out simulated participants, paths and seeds: path error, completion time, LDLJ.

    pip install -e '.[rl]'
    python examples/05_learn_arbitration.py                  # a quick run (a few k steps)
    python examples/05_learn_arbitration.py --steps 200000 --participants 5 --paths 1,2,3,4

The default run is short so that it finishes in a minute or two (see
``benchmarks/bench_rl.py`` for the long run and its figures). The reward counts path
error and time only, and the autonomy follows the planned path: a policy that learns
to hand the autonomy most of the authority (alpha near 1) scores best, and does.
"""

import argparse
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

import cosurg  # noqa: F401  (registers the environments)
from cosurg.control.learned import export_sb3
from cosurg.operators.simulated import SimulatedParticipant, sample_participants
from cosurg.study.metrics import integrated_path_error, ldlj, speed_profile
from cosurg.task.trajectory_follow import TaskConfig, TrialSpec, bundled_path, run_trial

ap = argparse.ArgumentParser(description="PPO on cosurg/Arbitration-v0, then learned:FILE")
ap.add_argument("--steps", type=int, default=4096)
ap.add_argument("--participants", type=int, default=1, help="held-out participants")
ap.add_argument("--paths", default="1", help="bundled paths to train and compare on")
ap.add_argument("--out", type=Path, default=Path("runs/examples/arbitration_policy.npz"))
args = ap.parse_args()
paths = tuple(int(p) for p in args.paths.split(","))
torch.set_num_threads(1)

venv = make_vec_env("cosurg/Arbitration-v0", n_envs=2, seed=0, env_kwargs={"paths": paths})
model = PPO("MlpPolicy", venv, seed=0, verbose=0, n_steps=1024 if args.steps < 20_000 else 2048)
model.learn(args.steps)
policy = export_sb3(model, args.out, venv.envs[0].unwrapped)
venv.close()
print(f"trained {args.steps} steps; policy exported to {policy}")

modes = ("none", "simple", "auto", f"learned:{policy}")
rows: dict[str, list[tuple[float, float, float]]] = {m: [] for m in modes}
for i, params in enumerate(sample_participants(args.participants, seed=10_000)):
    for path in paths:
        reference, planned = bundled_path(path)
        spec_seed = 10_000 + 10 * i + path
        for mode in modes:
            rec = run_trial(
                TrialSpec(reference, planned, mode, True, spec_seed),
                SimulatedParticipant(params),
                TaskConfig(),
            )
            t = np.concatenate([[0.0], rec.t + rec.period_s])
            pos = np.concatenate([reference[:1], rec.measured])
            rows[mode].append(
                (
                    integrated_path_error(pos, t, reference).time_mm_s,
                    rec.completion_time_s,
                    ldlj(speed_profile(pos, t), rec.period_s),
                )
            )
print(f"{'mode':<12} {'path error [mm s]':>18} {'time [s]':>9} {'LDLJ':>7}")
for mode, r in rows.items():
    a = np.array(r)
    name = "learned" if mode.startswith("learned:") else mode
    print(
        f"{name:<12} {np.median(a[:, 0]):18.2f} {np.nanmedian(a[:, 1]):9.2f} "
        f"{np.median(a[:, 2]):7.2f}"
    )
rec = run_trial(
    TrialSpec(*bundled_path(paths[0]), modes[-1], True, 10_000 + paths[0]),
    SimulatedParticipant(sample_participants(1, seed=10_000)[0]),
    TaskConfig(),
)
print(
    f"learned alpha over the first trial: median {np.median(rec.alpha):.2f}, "
    f"min {rec.alpha.min():.2f}, max {rec.alpha.max():.2f}"
)
