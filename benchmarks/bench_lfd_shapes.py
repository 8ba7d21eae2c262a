"""LfD on generated routes (issue 10): demo match and reproduction error per shape.

    python benchmarks/bench_lfd_shapes.py [--family helix] [--algo deep]

For every generated demonstration (:mod:`cosurg.demos.shapes`, length/distance
ratios 1.3-7.6) and both algorithms, prints the demo match, whether the greedy
path reaches the target, the reproduction error (mean/max distance from the
smoothed planned path to the demonstration), the wall time (learning and
planning), and the wall and CPU time of the IRL run alone, for the old
formulation (``IRLConfig.paper()``, cell-centre path) and the new defaults
(reward scale from the demonstration, path fitted to it). Targets: match >= 0.95,
reached, mean <= 0.3 mm, max <= 0.8 mm, up to ratio 6. Ends with the smallest
ratio at which each algorithm fails, before and after.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

from cosurg.demos import Demonstration
from cosurg.demos.shapes import FAMILIES, family, ratio
from cosurg.lfd import IRLConfig, learn, reproduction_error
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--family", choices=FAMILIES, action="append")
    ap.add_argument("--algo", choices=("deep", "linear"), action="append")
    args = ap.parse_args()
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
