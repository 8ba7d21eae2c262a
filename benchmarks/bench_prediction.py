"""Prediction error of every predictor for k = 1..10 periods ahead.

Run: ``.venv/bin/python benchmarks/bench_prediction.py``.

Data: the four bundled demonstrations (positions in mm at 100 Hz), in the task
frame (|p| ~ 80 mm) and shifted by the paper's robot-frame offset (255, -15, 370) mm,
where plain LMS meets the paper's 250-380 mm coordinates; then, clearly labelled, a
synthetic minimum-jerk trace with 30 um white tremor (the issue's quick check).

Errors: at every period t (from the second sample) each predictor, having seen
p(0..t), predicts p(t+1..t+10); e_k(t) = ||p_hat(t+k) - p(t+k)|| (Euclidean, mm).
"mean" is e_k averaged over k = 1..10 and t, reported as mean +- sd over the
demonstrations (the paper's 0.86 +- 0.35 mm is this kind of figure, over 5
participants); "RMSE k" is sqrt(mean_t e_k^2), averaged over the demonstrations.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from cosurg.control.prediction import ConstantVelocityPredictor, LMSConfig, LMSPredictor, Predictor
from cosurg.demos import load_bundled

M = 10
PAPER_OFFSET = np.array([255.0, -15.0, 370.0])
PREDICTORS: dict[str, Callable[[], Predictor]] = {
    "increment NLMS (default)": LMSPredictor,
    "NLMS, absolute": lambda: LMSPredictor(LMSConfig(variant="nlms")),
    "plain LMS, mu=1e-7": lambda: LMSPredictor(LMSConfig(variant="plain", mu=1e-7)),
    "plain LMS, mu=5e-5": lambda: LMSPredictor(LMSConfig(variant="plain", mu=5e-5)),
    "constant velocity": ConstantVelocityPredictor,
}


def errors(pred: Predictor, P: np.ndarray) -> np.ndarray:
    """(T, M) Euclidean k-step errors along the trace P (N, 3) [mm]."""
    out, errs = np.empty((M, 3)), []
    with np.errstate(over="ignore", invalid="ignore"):
        for t in range(len(P) - M):
            pred.update(P[t])
            if t >= 1:
                pred.predict_into(out)
                errs.append(np.linalg.norm(out - P[t + 1 : t + 1 + M], axis=1))
    return np.array(errs)


def minimum_jerk_with_tremor(seed: int, n_segments: int = 8) -> np.ndarray:
    """Synthetic stand-in: point-to-point minimum-jerk moves, 100 Hz, 30 um tremor."""
    rng = np.random.default_rng(seed)
    p, segs = PAPER_OFFSET.copy(), []
    for _ in range(n_segments):
        q = p + rng.uniform(-20, 20, 3)
        s = np.arange(0, 1, 0.01 / rng.uniform(1.5, 3.0))[:, None]
        segs.append(p + (q - p) * (10 * s**3 - 15 * s**4 + 6 * s**5))
        p = q
    path = np.concatenate(segs)
    return path + rng.normal(0, 0.03, path.shape)


def table(title: str, traces: list[np.ndarray]) -> None:
    print(f"\n{title}")
    head = "".join(f"{k:>7d}" for k in range(1, M + 1))
    print(f"  {'predictor':26s} {'mean +- sd [mm]':>17s}   RMSE k = {head}")
    for name, make in PREDICTORS.items():
        errs = [errors(make(), P) for P in traces]
        if not all(np.isfinite(e).all() for e in errs):
            first = min(int(np.argmin(np.isfinite(e).all(axis=1))) for e in errs)
            print(f"  {name:26s} diverged: non-finite after {first + 1} periods")
            continue
        means = np.array([e.mean() for e in errs])
        rmse = np.mean([np.sqrt((e**2).mean(axis=0)) for e in errs], axis=0)
        row = "".join(f"{r:7.3f}" for r in rmse)
        print(f"  {name:26s} {means.mean():8.3f} +- {means.std(ddof=1):5.3f}   {' ' * 9}{row}")


def timing() -> None:
    P = minimum_jerk_with_tremor(0)
    out = np.empty((M, 3))
    print("\ncost per control period (pure Python state, no arrays created)")
    for name in ("increment NLMS (default)", "constant velocity"):
        pred = PREDICTORS[name]()
        rows = list(P)
        t0 = time.perf_counter()
        for p in rows:
            pred.update(p)
        t_update = (time.perf_counter() - t0) / len(rows)
        t0 = time.perf_counter()
        for _ in rows:
            pred.predict_into(out)
        t_pred = (time.perf_counter() - t0) / len(rows)
        print(
            f"  {name:26s} update {t_update * 1e6:6.2f} us"
            f"   predict_into(10) {t_pred * 1e6:6.2f} us"
        )


def main() -> None:
    demos = [load_bundled(n).positions for n in range(1, 5)]
    print("paper (Sec. V-B): 0.86 +- 0.35 mm average prediction error, 5 participants")
    table("bundled demonstrations 1-4, task frame (|p| ~ 80 mm)", demos)
    table(
        "bundled demonstrations 1-4, + (255, -15, 370) mm (paper's robot frame)",
        [P + PAPER_OFFSET for P in demos],
    )
    table(
        "SYNTHETIC stand-in: minimum-jerk moves + 30 um tremor, 4 seeds",
        [minimum_jerk_with_tremor(s) for s in range(4)],
    )
    timing()


if __name__ == "__main__":
    main()
