"""IRL benchmark: both algorithms x both estimators on the four bundled demonstrations.

    python benchmarks/bench_irl.py [--episodes-linear 5000] [--quick]

Prints, per run: time per iteration (exact) or episode (sampled); the time and
number of iterations until the greedy path reaches the target and matches at
least 90 % of the demonstration's cells; the success rate from 200 seeded starts
in the paper's start box; and the eq. (12) convergence episode. Targets (issue
#2): exact deep run <= 1 s per demonstration, sampled <= 2 ms per episode, deep
sampled convergence within 1000 episodes; paper: 68.9 % (deep), 73.9 % (linear).
"""

from __future__ import annotations

import argparse

import numpy as np

from cosurg.demos import N_BUNDLED, load_bundled
from cosurg.lfd import GridMDP, IRLConfig, IRLHistory, discretise, evaluate_policy, make_irl


def first_good(h: IRLHistory) -> tuple[int, float]:
    """(iterations, seconds) until reached and demo_match >= 0.9, or (-1, nan)."""
    ok = np.flatnonzero(h.reached & (h.demo_match >= 0.9))
    return (int(h.episode[ok[0]]), float(h.elapsed_s[ok[0]])) if ok.size else (-1, float("nan"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes-deep", type=int, default=1000)
    ap.add_argument("--episodes-linear", type=int, default=5000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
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
