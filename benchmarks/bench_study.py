"""Study benchmark: simulated trials per second, and optionally the whole default study.

    python benchmarks/bench_study.py [--participants 1] [--workers 2] [--full]

Runs a study of ``--participants`` (default 1: 24 trials, default task settings) in a
temporary directory, in three timed stages: the LfD paths (4 paths x 4 IRL runs, no
cache), the trials (simulation, metrics, recording; trials per second, time per
trial, simulated seconds per wall second), and the report; then the time of one
evaluation of the paper's findings on the study's numbers (what a sweep repeats).
``--full`` runs the default study (5 participants, 120 trials, IRL included)
instead; target (issue #5 §7): <= 2 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

from cosurg.study.findings import evaluate_findings
from cosurg.study.paths import learn_paths
from cosurg.study.protocol import StudyConfig
from cosurg.study.report import ReportInputs, build_report
from cosurg.study.runner import run_study
from cosurg.study.store import StudyStore


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--participants", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--full", action="store_true", help="the default 5-participant study")
    args = ap.parse_args()
    config = StudyConfig(seed=args.seed)
    if not args.full:
        config = replace(config, participants=args.participants)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        cache = out / "cache"
        t0 = time.perf_counter()
        if args.workers > 1:
            with ProcessPoolExecutor(args.workers) as pool:
                learned = learn_paths(config, cache, pool.submit)
        else:
            learned = learn_paths(config, cache)
        t_lfd = time.perf_counter() - t0
        t1 = time.perf_counter()  # the LfD paths now come from the cache (~10 ms)
        res = run_study(config, out, progress=False, workers=args.workers, report=False)
        t_trials = time.perf_counter() - t1
        with StudyStore.open(res.db_path) as store:
            t2 = time.perf_counter()
            inputs = ReportInputs.from_store(store, config, learned, t_lfd + t_trials)
            build_report(inputs, out / "report.html")
            t_report = time.perf_counter() - t2
            rows = store.trials()
        numbers = inputs.numbers()
        n_eval = 2000
        t3 = time.perf_counter()
        for _ in range(n_eval):
            evaluate_findings(numbers)
        t_findings = (time.perf_counter() - t3) / n_eval
        sim_s = sum(r["duration_s"] for r in rows)
        n = len(rows)
        size_mb = res.db_path.stat().st_size / 1e6
    print(f"study: {config.participants} participants, {n} trials, workers={args.workers}")
    print(f"LfD (4 paths x 4 IRL runs):   {t_lfd:8.2f} s")
    print(
        f"trials:                      {t_trials:8.2f} s  {n / t_trials:6.1f} trials/s  "
        f"{1e3 * t_trials / n:6.1f} ms/trial (wall, {args.workers} workers)"
    )
    print(f"simulated time:              {sim_s:8.1f} s  {sim_s / t_trials:6.1f}x real time")
    print(f"report:                      {t_report:8.2f} s")
    print(
        f"findings on the study's numbers: {1e6 * t_findings:8.1f} us per evaluation "
        f"({n_eval} evaluations)"
    )
    total = t_lfd + t_trials + t_report
    print(f"whole run (LfD + trials + report): {total:.2f} s; database {size_mb:.1f} MB")


if __name__ == "__main__":
    main()
