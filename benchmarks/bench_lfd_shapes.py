"""LfD on generated routes (issue 10): demo match and reproduction error per shape.

    python benchmarks/bench_lfd_shapes.py [--family helix] [--algo deep] [--joint [--seeds 3]]

For every generated demonstration (:mod:`cosurg.demos.shapes`, length/distance
ratios 1.3-7.6) and both algorithms, prints the demo match, whether the greedy
path reaches the target, the reproduction error (mean/max distance from the
smoothed planned path to the demonstration), the wall time (learning and
planning), and the wall and CPU time of the IRL run alone, for the old
formulation (``IRLConfig.paper()``, cell-centre path) and the new defaults
(reward scale from the demonstration, path fitted to it). Targets: match >= 0.95,
reached, mean <= 0.3 mm, max <= 0.8 mm, up to ratio 6. Ends with the smallest
ratio at which each algorithm fails, before and after.

``--joint``: several demonstrations of one task from different starts
(:func:`cosurg.demos.shapes.joint`, 2-3 per route, ``cosurg learn --joint``) on
eight routes, over seeds: per run the demo match and ``reached`` of each
demonstration from its own start, the updates and the CPU time, for deep IRL
without the inward slope (``IRLConfig(inward_slope=False)``, the exact gradient:
"before"), with it (the defaults: "new"), and linear IRL. Target: every
demonstration matched >= 0.95 and reached.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

from cosurg.demos import Demonstration
from cosurg.demos.shapes import (
    FAMILIES,
    family,
    helix,
    joint,
    random_curve,
    ratio,
    spiral,
    uturn,
    zigzag,
)
from cosurg.lfd import IRLConfig, learn, learn_joint, reproduction_error
from cosurg.planning import plan_path

METHODS = {"old": (IRLConfig.paper(), False), "new": (IRLConfig(), True)}


@dataclass(frozen=True)
class Row:
    name: str
    ratio: float
    algo: str
    method: str
    match: float
    reached: bool
    mean_mm: float
    max_mm: float
    wall_s: float
    irl_s: float = 0.0  # wall time of the IRL run alone [s]
    irl_cpu_s: float = 0.0  # its CPU time [s]

    @property
    def route_ok(self) -> bool:
        """The route is reproduced: target reached, >= 95 % of the demonstrated cells."""
        return self.reached and self.match >= 0.95

    @property
    def ok(self) -> bool:
        """The route, and the planned path within 0.3 mm (mean) and 0.8 mm (max)."""
        return self.route_ok and self.mean_mm <= 0.3 and self.max_mm <= 0.8


def run(demo: Demonstration, algo: str, method: str) -> Row:
    cfg, fit = METHODS[method]
    t0, c0 = time.perf_counter(), time.process_time()
    done = learn(demo.positions, algo, cfg)
    cpu = time.process_time() - c0
    plan = plan_path(done.policy, demo.start, demo.target, fit_demonstrations=fit)
    mean, mx = (
        reproduction_error(plan.smooth_mm, demo.positions)
        if len(plan.smooth_mm) > 1
        else (float("inf"), float("inf"))
    )
    s = done.summary
    wall = time.perf_counter() - t0
    return Row(
        demo.name, ratio(demo), algo, method, s.demo_match, s.reached_target, mean, mx, wall,
        done.result.wall_s, cpu,
    )  # fmt: skip


def all_demos(families: tuple[str, ...] = FAMILIES) -> list[Demonstration]:
    out = [d for f in families for d in family(f).values()]
    return sorted(out, key=ratio)


def smallest_failing(rows: list[Row], route_only: bool = False) -> dict[tuple[str, str], float]:
    """(algo, method) -> smallest ratio of a failed shape (inf: none failed).

    ``route_only``: judge the route (match, reached) alone, not the reproduction error.
    """
    out: dict[tuple[str, str], float] = {}
    for r in rows:
        key = (r.algo, r.method)
        out.setdefault(key, float("inf"))
        if not (r.route_ok if route_only else r.ok):
            out[key] = min(out[key], r.ratio)
    return out


def print_row(r: Row) -> None:
    print(
        f"{r.name:<24} {r.ratio:>5.2f} {r.algo:>6} {r.method:>4} {r.match:>6.2f} "
        f"{r.reached!s:>7} {r.mean_mm:>7.3f} {r.max_mm:>7.3f} {r.wall_s:>7.2f}s "
        f"{r.irl_s:>6.2f}s {r.irl_cpu_s:>6.2f}s {'ok' if r.ok else 'FAIL'}",
        flush=True,
    )


JOINT_METHODS = {
    "deep before": ("deep", IRLConfig(inward_slope=False)),
    "deep new": ("deep", IRLConfig()),
    "linear": ("linear", IRLConfig()),
}


def joint_bases() -> list[Demonstration]:
    return [
        uturn(10.0), uturn(25.0), uturn(40.0), helix(1.0), helix(2.0), spiral(1.5),
        zigzag(3), random_curve(6.0, seed=5),
    ]  # fmt: skip


def run_joint(n_seeds: int) -> None:
    """Joint learning on generated families: per run, each demonstration's match."""
    print(f"\n{'route':<24} {'n':>2} {'seed':>4} {'method':>11} {'updates':>7} {'cpu':>6}  "
          "match/reached per demonstration")  # fmt: skip
    fails = dict.fromkeys(JOINT_METHODS, 0)
    n_runs, cpu_all = 0, dict.fromkeys(JOINT_METHODS, 0.0)
    for k, base in enumerate(joint_bases()):
        for n in (2, 3):
            demos = [d.positions for d in joint(base, n, seed=2 * k + n)]
            for seed in range(n_seeds):
                n_runs += 1
                for method, (algo, cfg) in JOINT_METHODS.items():
                    c0 = time.process_time()
                    done = learn_joint(demos, algo, cfg, seed=seed)
                    cpu = time.process_time() - c0
                    cpu_all[method] += cpu
                    per = [(s.demo_match, s.reached_target) for s in done.per_demo]
                    ok = all(r and m >= 0.95 for m, r in per)
                    fails[method] += not ok
                    cells = " ".join(f"{m:.2f}{'' if r else '!'}" for m, r in per)
                    print(f"{base.name:<24} {n:>2} {seed:>4} {method:>11} "
                          f"{len(done.result.history):>7} {cpu:>5.2f}s  {cells}"
                          f"{'' if ok else '  FAIL'}", flush=True)  # fmt: skip
    print(f"\nruns with a demonstration not reproduced (match < 0.95 or not reached), of {n_runs}:")
    for method in JOINT_METHODS:
        print(f"  {method:>11}: {fails[method]}  (cpu {cpu_all[method]:.0f} s in all)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--family", choices=FAMILIES, action="append")
    ap.add_argument("--algo", choices=("deep", "linear"), action="append")
    ap.add_argument("--joint", action="store_true", help="several demonstrations, --joint")
    ap.add_argument("--seeds", type=int, default=3, help="--joint: net seeds per family")
    args = ap.parse_args()
    if args.joint:
        with open("/proc/loadavg") as f:
            print("load average:", " ".join(f.read().split()[:3]))
        run_joint(args.seeds)
        return
    families = tuple(args.family or FAMILIES)
    algos = tuple(args.algo or ("deep", "linear"))
    with open("/proc/loadavg") as f:
        print("load average:", " ".join(f.read().split()[:3]))
    print(
        f"{'shape':<24} {'ratio':>5} {'algo':>6} {'meth':>4} {'match':>6} {'reached':>7} "
        f"{'mean mm':>7} {'max mm':>7} {'wall':>8} {'irl':>7} {'irl cpu':>7}"
    )
    rows = []
    for demo in all_demos(families):
        for algo in algos:
            for method in METHODS:
                rows.append(run(demo, algo, method))
                print_row(rows[-1])
    print("\nsmallest length/distance ratio that fails (inf: none up to the largest tried)")
    route = smallest_failing(rows, route_only=True)
    for (algo, method), r in sorted(smallest_failing(rows).items()):
        print(
            f"  {algo:>6} {method}: route {route[(algo, method)]:.2f}, route + reproduction {r:.2f}"
        )


if __name__ == "__main__":
    main()
