"""Sweep benchmark: summary-only simulated trials per second, per executor.

    python benchmarks/bench_sweep.py [--studies 6] [--participants 5] [--cache DIR] [--no-ray]

Runs the same ``--studies`` summary-only studies (``--participants`` each, the default
protocol: 24 trials per participant, default task settings, kinematic backend) on
three executors: local with 1 and 2 worker processes, and Ray with a local 2-CPU
cluster (skipped, with the reason, if Ray is not importable). Each executor first
runs one warm-up study per worker (imports, numba cache load), then the timed ones;
trials/s counts the trials of the timed studies over their wall time. The results
are checked to be identical across executors.

The LfD paths come from ``--cache`` (default ``.cache/bench-sweep``; the first run
learns them: minutes). Issue 11's target: >= 200 trials/s on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace
from pathlib import Path

from cosurg.study.executor import Executor, make_executor
from cosurg.study.paths import learn_paths
from cosurg.study.protocol import StudyConfig
from cosurg.study.summary import StudySummary, StudyTask, run_summary_study
from cosurg.study.sweep import study_seed


def _same(s: StudySummary) -> str:
    return repr((s.trials, s.verdicts, s.effects, s.metrics))


def _bench(ex: Executor, warm: list[StudyTask], tasks: list[StudyTask]) -> tuple[float, list[str]]:
    with ex:
        list(ex.imap(run_summary_study, warm))
        t0 = time.perf_counter()
        out = dict(ex.imap(run_summary_study, tasks))
        wall = time.perf_counter() - t0
    n = sum(len(s.trials) for s in out.values())
    return n / wall, [_same(out[i]) for i in range(len(tasks))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--studies", type=int, default=6)
    ap.add_argument("--participants", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", default=".cache/bench-sweep")
    ap.add_argument("--no-ray", action="store_true")
    args = ap.parse_args()
    base = StudyConfig(participants=args.participants, seed=args.seed)
    t0 = time.perf_counter()
    paths = learn_paths(base, Path(args.cache))
    print(f"paths: {time.perf_counter() - t0:.1f} s (cache {args.cache})")

    def task(k: int) -> StudyTask:
        return StudyTask(f"s{k}", replace(base, seed=study_seed(args.seed, 0, k)), paths)

    tasks = [task(k) for k in range(args.studies)]
    warm = [task(10_000 + k) for k in range(2)]
    runs = [("local, 1 worker", "local", 1), ("local, 2 workers", "local", 2)]
    if args.no_ray:
        print("ray: skipped (--no-ray)")
    else:
        try:
            import ray  # noqa: F401

            runs.append(("ray, local 2-CPU cluster", "ray", 2))
        except ImportError:
            print("ray: skipped (not importable; pip install 'cosurg[ray]')")
    n_trials = args.studies * args.participants * 24
    print(f"{args.studies} studies x {args.participants} participant(s) = {n_trials} trials")
    print("load average before: {:.2f} {:.2f} {:.2f} (2 cores)".format(*os.getloadavg()))
    ref: list[str] | None = None
    for label, name, workers in runs:
        rate, results = _bench(make_executor(name, workers), warm[:workers], tasks)
        same = "" if ref is None else ("  (identical results)" if results == ref else "  DIFFER")
        ref = ref or results
        print(f"{label:28s} {rate:7.1f} trials/s{same}")
    print("load average after: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))


if __name__ == "__main__":
    main()
