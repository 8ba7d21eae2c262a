"""RL benchmark (issue #11): PPO on both environments, learning curves and final tables.

    python benchmarks/bench_rl.py                      # both parts
    python benchmarks/bench_rl.py --part trajectory --steps 300000
    python benchmarks/bench_rl.py --part arbitration --steps 200000 --out runs/arb.npz
    python benchmarks/bench_rl.py --part compare --out runs/arb.npz   # only the table

Part ``trajectory``: PPO with Stable-Baselines3's default hyper-parameters on
``cosurg/TrajectoryFollow-v0`` with no ``env_kwargs`` (4 envs from ``make_vec_env``);
every ``--eval-every`` steps, 10 deterministic episodes (seeds 1000..1009) and their
successes, next to the stochastic policy's. Target (issue #11): >= 9/10 deterministic
successes within 300 k steps.

Part ``arbitration``: PPO (default hyper-parameters) on ``cosurg/Arbitration-v0``, the
policy exported to ``.npz`` (:func:`cosurg.control.learned.export_sb3`), then the modes
``none``, ``simple``, ``auto`` and ``learned:FILE`` run through :func:`run_trial` on the
same held-out participants, paths and seeds: median path error, completion time, success,
LDLJ and the mean dominance factor alpha (the autonomy's share of the authority). The
reward has an authority term (``w_authority`` times the integral of alpha², see
:mod:`cosurg.task.arbitration_env`; ``--w-authority 0`` trains without it). Target:
learned median path error below auto's and none's, completion time no worse than auto's.
Figures are printed as measured, with the verdict on each target.

Requires the ``cosurg[rl]`` extra. Uses one torch thread (the machine has 2 cores).

Measured on 2026-12-16 (2 cores shared with four other jobs, load 6-9: wall times are
not representative), PPO defaults, 4 envs, seed 0, held-out participants from seed
10 000; median path error [mm s], median time [s], mean alpha:

    run                                 learned          auto             none
    w_authority 0 (before the term)     0.144            7.26             -
    w_authority 0.5, 131 k, 5 people    0.145 3.98 0.99  5.36 5.96 0.04   6.47 6.02 0
    w_authority 1 (default), 41 k, 3    7.24  6.69 0.02  7.26 6.77 0.04   8.63 6.72 0
    w_authority 2, 41 k, 3 people       4.53  6.26 0.12  7.26 6.77 0.04   8.63 6.72 0

At 0.5 the policy still hands the autonomy nearly all the authority. At 1 and 2, after
41 k steps, it keeps alpha low: at 1 it is auto's equal (7.24 vs 7.26 mm s: the
target "below auto's" is met by 0.2 %, not by a meaningful margin), and its return
(-11.0) is worse than what the constant alpha = 0.5 of "simple" scores under the same
reward (about -5.3 from simple's medians: 1.62 + 0.5 x 4.96 + 1 x 0.25 x 4.96): PPO
with default hyper-parameters did not find the shared optimum in 41 k steps.
Reproduce: ``--part arbitration --steps 40000 --eval-every 40000 --n-eval 3
--w-authority 1``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def _evaluate(model, env_id: str, n: int, deterministic: bool, kwargs: dict) -> tuple[int, float]:
    import gymnasium as gym

    env = gym.make(env_id, **kwargs)
    wins, ret = 0, 0.0
    for i in range(n):
        obs, _ = env.reset(seed=1000 + i)
        done = False
        while not done:
            a, _ = model.predict(obs, deterministic=deterministic)
            obs, r, term, trunc, info = env.step(a)
            ret += float(r)
            done = term or trunc
        wins += bool(info["success"])
    env.close()
    return wins, ret / n


def part_trajectory(steps: int, eval_every: int, seed: int, kwargs: dict) -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    import cosurg  # noqa: F401  (registers the environments)

    env_id = "cosurg/TrajectoryFollow-v0"
    print(f"== TrajectoryFollow: PPO defaults, make_vec_env(n_envs=4), env_kwargs={kwargs}")
    venv = make_vec_env(env_id, n_envs=4, seed=seed, env_kwargs=kwargs)
    model = PPO("MlpPolicy", venv, seed=seed, verbose=0)
    det0, ret0 = _evaluate(model, env_id, 3, True, kwargs)
    print(
        f"{'steps':>8} {'det. wins':>9} {'det. return':>11} {'stoch. wins':>11} "
        f"{'stoch. return':>13} {'wall s':>7}"
    )
    print(f"{0:8d} {det0:8d}/3 {ret0:11.2f} {'':>11} {'':>13} {0.0:7.0f}")
    t0, done = time.perf_counter(), 0
    first_hit = None
    while done < steps:
        model.learn(eval_every, reset_num_timesteps=False, progress_bar=False)
        done = int(model.num_timesteps)
        det, dret = _evaluate(model, env_id, 10, True, kwargs)
        if done >= steps:  # the stochastic policy at the end only (evaluation is costly)
            sto, sret = _evaluate(model, env_id, 10, False, kwargs)
            stoch = f"{sto:9d}/10 {sret:13.2f}"
        else:
            stoch = f"{'':>11} {'':>13}"
        print(
            f"{done:8d} {det:7d}/10 {dret:11.2f} {stoch} {time.perf_counter() - t0:7.0f}",
            flush=True,
        )
        if det >= 9 and first_hit is None:
            first_hit = done
    print(
        f"target >= 9/10 deterministic successes within {steps} steps: "
        + (f"reached at {first_hit} steps" if first_hit else "NOT reached")
    )
    venv.close()


def part_arbitration(
    steps: int, eval_every: int, seed: int, out: Path, n_eval: int, kwargs: dict
) -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    import cosurg  # noqa: F401
    from cosurg.control.learned import export_sb3
    from cosurg.task.registration import ARBITRATION_ENV_ID

    venv = make_vec_env(ARBITRATION_ENV_ID, n_envs=4, seed=seed, env_kwargs=kwargs)
    names = ("w_error", "w_time", "w_smooth", "w_authority")
    w = dict(zip(names, venv.envs[0].unwrapped.weights, strict=True))
    print(f"== Arbitration: PPO defaults, make_vec_env(n_envs=4), reward weights {w}")
    model = PPO("MlpPolicy", venv, seed=seed, verbose=0)
    print(f"{'steps':>8} {'mean return (10 det. episodes)':>30} {'wall s':>7}")
    t0, done = time.perf_counter(), 0
    while done < steps:
        model.learn(eval_every, reset_num_timesteps=False, progress_bar=False)
        done = int(model.num_timesteps)
        _, ret = _evaluate(model, ARBITRATION_ENV_ID, 10, True, kwargs)
        print(f"{done:8d} {ret:30.3f} {time.perf_counter() - t0:7.0f}", flush=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    export_sb3(model, out, venv.envs[0].unwrapped)
    print(f"exported the policy to {out}")
    venv.close()
    compare_modes(("none", "simple", "auto", f"learned:{out}"), n_participants=n_eval, seed=10_000)
    tick_cost(out)


def compare_modes(modes, n_participants: int, seed: int, paths=(1, 2, 3, 4)) -> dict:
    """Run every mode on the same held-out participants, paths, disturbances and seeds."""
    from cosurg.operators.simulated import SimulatedParticipant, sample_participants
    from cosurg.study.metrics import integrated_path_error, ldlj, speed_profile
    from cosurg.task.config import TaskConfig
    from cosurg.task.trajectory_follow import TrialSpec, bundled_path, run_trial

    cfg = TaskConfig()
    people = sample_participants(n_participants, seed)
    rows: dict[str, list[tuple[float, float, bool, float, float]]] = {m: [] for m in modes}
    for i, params in enumerate(people):
        for path in paths:
            ref, plan = bundled_path(path)
            for dist in (False, True):
                trial_seed = seed + 1000 * i + 10 * path + int(dist)
                for mode in modes:
                    rec = run_trial(
                        TrialSpec(ref, plan, mode, dist, trial_seed),
                        SimulatedParticipant(params),
                        cfg,
                    )
                    t = np.concatenate([[0.0], rec.t + rec.period_s])
                    pos = np.concatenate([ref[:1], rec.measured])
                    err = integrated_path_error(pos, t, ref).time_mm_s
                    sm = ldlj(speed_profile(pos, t), rec.period_s)
                    rows[mode].append(
                        (err, rec.completion_time_s, rec.success, sm, float(np.mean(rec.alpha)))
                    )
    print(
        f"\n{n_participants} held-out participants x {len(paths)} paths x disturbance off/on, "
        "same seeds for every mode:"
    )
    print(
        f"{'mode':<40} {'median path error [mm s]':>24} {'median time [s]':>15} "
        f"{'success':>8} {'median LDLJ':>11} {'mean alpha':>10}"
    )
    med: dict[str, tuple[float, float]] = {}
    for mode, r in rows.items():
        a = np.array(r, dtype=float)
        med[mode] = (float(np.median(a[:, 0])), float(np.nanmedian(a[:, 1])))
        print(
            f"{mode:<40} {med[mode][0]:24.3f} {med[mode][1]:15.2f} "
            f"{int(a[:, 2].sum()):4d}/{len(a):<3d} {np.median(a[:, 3]):11.2f} "
            f"{np.mean(a[:, 4]):10.3f}",
            flush=True,
        )
    learned = [m for m in modes if m.startswith("learned:")]
    for m in learned:
        if "auto" in med and "none" in med:
            ok_err = med[m][0] < min(med["auto"][0], med["none"][0])
            ok_t = med[m][1] <= med["auto"][1]
            print(
                f"target, {m}: median path error below auto's and none's: "
                f"{'met' if ok_err else 'NOT met'}; median time no worse than auto's: "
                f"{'met' if ok_t else 'NOT met'}"
            )
    return rows


def tick_cost(policy_file: Path, n: int = 20_000) -> None:
    """Cost of one learned-arbitration update vs the fuzzy one, and allocations."""
    import tracemalloc

    from cosurg.control.arbitration import ArbitrationConfig, make_arbitration

    rng = np.random.default_rng(0)
    inputs = list(
        zip(
            rng.uniform(0, 180, n).tolist(),
            rng.uniform(0, 10, n).tolist(),
            rng.uniform(0, 2, n).tolist(),
            strict=True,
        )
    )
    print("\narbitration update cost (one call per control tick):")
    for mode in ("auto", f"learned:{policy_file}"):
        arb = make_arbitration(ArbitrationConfig(mode=mode))
        alpha = arb.initial_alpha()
        times = np.empty(n)
        clock = time.perf_counter_ns
        for k, (e, l, d) in enumerate(inputs):
            t0 = clock()
            alpha = arb.update(alpha, e, l, d)
            times[k] = clock() - t0
        tracemalloc.start()
        base = tracemalloc.get_traced_memory()[0]
        for e, l, d in inputs[:2000]:
            alpha = arb.update(alpha, e, l, d)
        grown = tracemalloc.get_traced_memory()[0] - base
        tracemalloc.stop()
        print(
            f"  {mode:<40} median {np.median(times) / 1e3:6.1f} us, "
            f"p99 {np.percentile(times, 99) / 1e3:6.1f} us, "
            f"memory grown over 2000 calls: {grown} B"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--part",
        choices=("trajectory", "arbitration", "both", "compare"),
        default="both",
        help="compare: only the comparison of --out with Table I",
    )
    ap.add_argument("--steps", type=int, default=300_000)
    ap.add_argument("--eval-every", type=int, default=50_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mode", default=None, help="TrajectoryFollow mode (default: the env's)")
    ap.add_argument("--out", type=Path, default=Path("runs/bench_rl/arbitration.npz"))
    ap.add_argument("--n-eval", type=int, default=10, help="held-out participants")
    ap.add_argument(
        "--w-authority",
        type=float,
        default=None,
        help="Arbitration-v0's w_authority (default: the env's)",
    )
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    np.set_printoptions(precision=3)
    kwargs = {} if args.mode is None else {"mode": args.mode}
    if args.part in ("trajectory", "both"):
        part_trajectory(args.steps, args.eval_every, args.seed, kwargs)
    if args.part in ("arbitration", "both"):
        arb_kwargs = {} if args.w_authority is None else {"w_authority": args.w_authority}
        part_arbitration(args.steps, args.eval_every, args.seed, args.out, args.n_eval, arb_kwargs)
    if args.part == "compare":
        compare_modes(("none", "simple", "auto", f"learned:{args.out}"), args.n_eval, 10_000)
        tick_cost(args.out)


if __name__ == "__main__":
    main()
