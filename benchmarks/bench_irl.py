"""IRL benchmark: the bundled demonstrations, time against resolution, shapes before/after.

    python benchmarks/bench_irl.py [--episodes-linear 5000] [--skip bundled,resolution,shapes]

Section "resolution" (issue 10): exact deep IRL on bundled:1 at 22, 44, 64 and 96
cells per axis: "old" (``IRLConfig.paper()`` with the NumPy solver, cell-centre
path), "new/np" (the new formulation with the NumPy solver) and "new" (the
defaults: compiled Gauss-Seidel solver, path fitted to the demonstration): wall
and CPU time, updates, demo match and reproduction error (mean/max distance from
the smoothed planned path to the demonstration), with the load average. Above
``--full-up-to`` (NumPy) or ``--full-up-to-compiled`` cells per axis only
``--probe`` updates run and the whole run is extrapolated to ``iterations``
updates (marked ``~``; "new/np" as many as "new" took at that resolution when it
ran fully, else ``iterations``, an upper bound since it stops early).
Target: new, 22^3 (the default): <= 2 s.

Section "shapes": the smallest length/distance ratio of a generated shape
(benchmarks/bench_lfd_shapes.py) at which each algorithm fails, before and after.

Section "bundled":
Prints, per run: time per iteration (exact) or episode (sampled); the time and
number of iterations until the greedy path reaches the target and matches at
least 90 % of the demonstration's cells; the success rate from 200 seeded starts
in the paper's start box; and the eq. (12) convergence episode. Targets (issue
#2): exact deep run <= 1 s per demonstration, sampled <= 2 ms per episode, deep
sampled convergence within 1000 episodes; paper: 68.9 % (deep), 73.9 % (linear).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from bench_lfd_shapes import METHODS, all_demos, run, smallest_failing
from cosurg.demos import N_BUNDLED, load_bundled
from cosurg.lfd import (
    GridMDP,
    IRLConfig,
    IRLHistory,
    discretise,
    evaluate_policy,
    learn,
    make_irl,
    reproduction_error,
)
from cosurg.lfd.mdp import estimated_bytes
from cosurg.planning import plan_path
from cosurg.workspace import Grid


def first_good(h: IRLHistory) -> tuple[int, float]:
    """(iterations, seconds) until reached and demo_match >= 0.9, or (-1, nan)."""
    ok = np.flatnonzero(h.reached & (h.demo_match >= 0.9))
    return (int(h.episode[ok[0]]), float(h.elapsed_s[ok[0]])) if ok.size else (-1, float("nan"))


RESOLUTION_METHODS = {
    # the defaults: new formulation, compiled Gauss-Seidel solver
    "new": (IRLConfig(), True),
    # the new formulation with the NumPy solver: what the compiled solver replaces
    "new/np": (IRLConfig(solver="numpy"), True),
    # the paper's formulation and the NumPy solver (issue 10's "today")
    "old": (IRLConfig.paper(solver="numpy"), False),
}


def load() -> str:
    with open("/proc/loadavg") as f:
        return " ".join(f.read().split()[:3])


def resolution(full_up_to: int, full_up_to_compiled: int, probe: int) -> None:
    demo = load_bundled(1)
    # The compiled solver's one-time cost per process (numba import, cached kernels
    # loaded on their first call), kept out of the per-demonstration figures.
    t0, c0 = time.perf_counter(), time.process_time()
    learn(demo.positions, "deep", IRLConfig(iterations=1), mdp=GridMDP(Grid(shape=(4, 4, 4))))
    print(
        f"compiled solver start-up, once per process: {time.perf_counter() - t0:.2f} s wall, "
        f"{time.process_time() - c0:.2f} s cpu"
    )
    print(f"exact deep IRL on bundled:1 against resolution (load {load()}; ~: extrapolated")
    print(f"from {probe} updates; cpu = process time, less sensitive to the load than wall)")
    print(
        f"{'cells':>6} {'method':>6} {'memory':>8} {'updates':>7} {'per upd':>9} {'wall':>9} "
        f"{'cpu':>8} {'match':>6} {'repro mean/max mm':>18}"
    )
    for n in (22, 44, 64, 96):
        grid = Grid(shape=(n, n, n))
        t0, c0 = time.perf_counter(), time.process_time()
        mdp = GridMDP(grid)
        build_s, build_cpu = time.perf_counter() - t0, time.process_time() - c0
        new_updates = None  # updates of the full "new" run: new/np takes as many
        for method, (cfg, fit) in RESOLUTION_METHODS.items():
            full = n <= (full_up_to_compiled if cfg.solver == "compiled" else full_up_to)
            run_cfg = cfg if full else replace(cfg, iterations=probe, patience=0)
            c0 = time.process_time()
            done = learn(demo.positions, "deep", run_cfg, mdp=mdp)
            cpu = time.process_time() - c0
            res = done.result
            per = res.wall_s / len(res.history)
            if full:
                whole = f"{res.wall_s + build_s:8.2f}s {cpu + build_cpu:7.2f}s"
                plan = plan_path(done.policy, demo.start, demo.target, fit_demonstrations=fit)
                m, x = reproduction_error(plan.smooth_mm, demo.positions)
                quality = f"{done.summary.demo_match:>6.2f} {m:>8.3f} / {x:5.3f}"
                updates = f"{len(res.history):>7}"
                new_updates = len(res.history) if method == "new" else new_updates
            else:
                # Old: a fixed 40 updates. New/np: as many as "new" took (the same
                # reward to the solvers' tolerance), else at most `iterations`.
                est = new_updates if method == "new/np" and new_updates else cfg.iterations
                k = est / len(res.history)
                whole = f"~{per * est + build_s:7.1f}s ~{cpu * k + build_cpu:6.1f}s"
                quality = f"{'-':>6} {'-':>18}"
                updates = f"~{est:>6}"
            print(
                f"{n:>4}^3 {method:>6} {estimated_bytes(grid, 26) / 1e6:>6.0f}MB {updates} "
                f"{1e3 * per:>7.0f}ms {whole} {quality}",
                flush=True,
            )
    print(f"(load at the end: {load()})\n")


def shapes() -> None:
    print("generated shapes: smallest length/distance ratio that fails (match >= 0.95, reached,")
    print("repro mean <= 0.3 mm, max <= 0.8 mm); inf: none failed up to ratio 7.6")
    rows = [run(d, algo, m) for d in all_demos() for algo in ("deep", "linear") for m in METHODS]
    table = smallest_failing(rows)
    route = smallest_failing(rows, route_only=True)
    for algo in ("deep", "linear"):
        before, after = table[(algo, "old")], table[(algo, "new")]
        rb, ra = route[(algo, "old")], route[(algo, "new")]
        n_fail = sum(1 for r in rows if r.algo == algo and r.method == "new" and not r.ok)
        print(
            f"  {algo:>6}: route only: before {rb:.2f}, after {ra:.2f}; route + reproduction: "
            f"before {before:.2f}, after {after:.2f} ({n_fail} shapes fail after)"
        )
    for r in rows:
        if r.method == "new" and not r.ok:
            print(f"    fails after: {r.name} (ratio {r.ratio:.2f}) {r.algo}: match {r.match:.2f}, "
                  f"repro {r.mean_mm:.2f}/{r.max_mm:.2f} mm")  # fmt: skip
    print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes-deep", type=int, default=1000)
    ap.add_argument("--episodes-linear", type=int, default=5000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--skip", default="", help="comma-separated sections to skip")
    ap.add_argument(
        "--full-up-to", type=int, default=22, help="largest fully run resolution (NumPy solver)"
    )
    ap.add_argument("--full-up-to-compiled", type=int, default=64, help="the same, compiled solver")
    ap.add_argument("--probe", type=int, default=3, help="updates timed above --full-up-to")
    args = ap.parse_args()
    skip = set(args.skip.split(",")) - {""}
    if "resolution" not in skip:
        resolution(args.full_up_to, args.full_up_to_compiled, args.probe)
    if "shapes" not in skip:
        shapes()
    if "bundled" in skip:
        return
    mdp = GridMDP()
    print(
        f"{'run':<16} {'demo':>4} {'per it':>10} {'whole':>8} {'to 90%':>14} "
        f"{'success':>8} {'conv':>6} {'match':>6}"
    )
    totals: dict[str, list[dict[str, float]]] = {}
    for estimator in ("exact", "sampled"):
        for algo in ("deep", "linear"):
            episodes = args.episodes_deep if algo == "deep" else args.episodes_linear
            cfg = IRLConfig(estimator=estimator, episodes=episodes)
            key = f"{algo}/{estimator}"
            for n in range(1, N_BUNDLED + 1):
                demo = load_bundled(n)
                states = discretise(mdp, demo.positions)
                res = make_irl(algo, mdp, cfg, seed=args.seed).fit(states)
                s = evaluate_policy(mdp, res, states, demo.start, seed=args.seed)
                it_good, t_good = first_good(res.history)
                per_it_ms = 1e3 * res.wall_s / len(res.history)
                totals.setdefault(key, []).append(
                    {
                        "wall": res.wall_s,
                        "per_it": per_it_ms,
                        "sr": s.success_rate,
                        "conv": s.convergence_episode,
                        "good": it_good,
                    }
                )
                print(
                    f"{key:<16} {n:>4} {per_it_ms:>8.2f}ms {res.wall_s:>7.2f}s "
                    f"{it_good:>6} {t_good:>6.2f}s {100 * s.success_rate:>7.1f}% "
                    f"{s.convergence_episode:>6} {s.demo_match:>6.2f}"
                )
    print("\nmeans over the four demonstrations")
    for key, rows in totals.items():
        m = {k: np.mean([r[k] for r in rows]) for k in rows[0]}
        print(
            f"{key:<16} per it {m['per_it']:.2f} ms, whole run {m['wall']:.2f} s, "
            f"success {100 * m['sr']:.1f} %, convergence episode {m['conv']:.0f}, "
            f"iterations to 90 % match {m['good']:.0f}"
        )
    print(
        "paper: success 68.9 % (deep), 73.9 % (linear); convergence <= 1000 (deep), ~5000 (linear)"
    )


if __name__ == "__main__":
    main()
