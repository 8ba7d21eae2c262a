"""05 - Learn the dominance factor with PPO and run it in the study as a fourth mode.

Trains Stable-Baselines3's PPO (default hyper-parameters) on ``cosurg/Arbitration-v0``,
whose reward counts the path error, the completion time, alpha's smoothness and the
authority taken from the operator (``w_authority`` times the integral of alpha²), and
exports the policy to ``.npz`` (evaluated with NumPy in the control tick, no torch).
It then runs the study with the modes ``none,simple,auto,learned:FILE``, as

    cosurg study --modes none,simple,auto,learned:FILE --out DIR

does, and prints where the learned arbitration stands against Table I's modes on path
error, completion time and LDLJ: medians and Dunn's test over all four modes.

    pip install -e '.[rl]'
    python examples/05_learn_arbitration.py           # quick: 2 k steps, 1 participant, path 1
    python examples/05_learn_arbitration.py --full    # 200 k steps, then the whole CLI study

The quick run (the one CI runs) trains far too briefly to learn much, and its study
learns its path with a cheap IRL (10 updates, 20-episode curves); it shows the
plumbing. ``--full`` trains 200 k steps and runs ``cosurg study`` itself (5
participants, 4 paths, 2 tasks, 4 modes: 160 trials). ``benchmarks/bench_rl.py`` has
the learning curve and the comparison on held-out participants.
"""

import argparse
import hashlib
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

import cosurg  # noqa: F401  (registers the environments)
from cosurg.cli import main as cosurg_cli
from cosurg.control.learned import export_sb3
from cosurg.lfd import IRLConfig
from cosurg.study import StudyStore, run_study
from cosurg.study.findings import fmt_num, fmt_p, mode_comparisons, trial_values
from cosurg.study.inputs import compute_stats
from cosurg.study.protocol import MODES, StudyConfig, mode_label

ap = argparse.ArgumentParser(description="PPO on cosurg/Arbitration-v0, then a 4-mode study")
ap.add_argument("--full", action="store_true", help="200 k steps and the whole CLI study")
ap.add_argument("--steps", type=int, default=None, help="PPO steps (2048; --full: 200000)")
ap.add_argument("--out", type=Path, default=Path("runs/examples/05"))
args = ap.parse_args()
steps = args.steps or (200_000 if args.full else 2048)
paths = (1, 2, 3, 4) if args.full else (1,)
torch.set_num_threads(1)

# 1. Train and export.
venv = make_vec_env("cosurg/Arbitration-v0", n_envs=2, seed=0, env_kwargs={"paths": paths})
model = PPO("MlpPolicy", venv, seed=0, verbose=0, n_steps=1024 if steps < 20_000 else 2048)
model.learn(steps)
policy = export_sb3(model, args.out / "arbitration_policy.npz", venv.envs[0].unwrapped)
venv.close()
print(f"trained {steps} steps; policy exported to {policy}")

# 2. The study with a fourth mode. A rerun with the same policy resumes its study.
modes = (*MODES, f"learned:{policy}")
study_dir = args.out / f"study-{hashlib.sha256(policy.read_bytes()).hexdigest()[:8]}"
resume = (study_dir / "study.db").exists()
if args.full:
    argv = ["study", "--out", str(study_dir), "--modes", ",".join(modes)]
    print("cosurg " + " ".join(argv))
    if cosurg_cli(argv + (["--resume"] if resume else [])) != 0:
        raise SystemExit("the study failed")
else:  # the same study, small: 1 participant, 1 path, cheap IRL
    config = StudyConfig(
        participants=1, paths=paths, irl=IRLConfig(iterations=10), curve_episodes_deep=20,
        curve_episodes_linear=20, modes=modes,
    )  # fmt: skip
    res = run_study(config, study_dir, resume=resume, progress=False, workers=1)
    print(f"study: {res.n_trials} trials; report {res.report_path}")

# 3. Where learned stands against Table I's modes.
with StudyStore.open(study_dir / "study.db") as store:
    trials = store.trials(status="done")
labels = tuple(mode_label(m) for m in modes)
learned = labels[-1]
print(f"\nmedians over the study's trials (tasks 1 and 2), {learned} = {policy}:")
print(f"{'mode':<24} {'path error [mm s]':>17} {'time [s]':>9} {'LDLJ':>7} {'mean alpha':>10}")
for m in labels:
    v = {k: trial_values(trials, k, mode=m) for k in ("path_error_mm_s", "ldlj", "alpha_mean")}
    t = trial_values(trials, "completion_time_s", mode=m)
    print(
        f"{m:<24} {np.median(v['path_error_mm_s']):17.2f} "
        f"{np.median(t) if t.size else float('nan'):9.2f} {np.median(v['ldlj']):7.2f} "
        f"{np.mean(v['alpha_mean']):10.3f}"
    )
stats = compute_stats(trials, labels)
metrics = ("path_error_mm_s", "completion_time_s", "ldlj")
print(f"\n{learned} against Table I's modes (Dunn, Bonferroni, over all {len(labels)} modes):")
for c in mode_comparisons(stats, learned, MODES, metrics):
    p = "n/a" if np.isnan(c.p_adjusted) else f"p = {fmt_p(c.p_adjusted)}"
    print(
        f"  task {c.task} {c.metric:<18} vs {c.other:<7} {fmt_num(c.median):>7} vs "
        f"{fmt_num(c.other_median):>7}  {p:<12} {c.verdict}"
    )
