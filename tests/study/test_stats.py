"""Tests for cosurg.study.stats against hand-computed rank statistics."""

from __future__ import annotations

import itertools
import math
import random

import numpy as np
import pytest
import scikit_posthocs

from cosurg.errors import DataError
from cosurg.study import stats
from cosurg.study.stats import (
    cliffs_delta,
    epsilon_squared,
    friedman_wilcoxon,
    kendalls_w,
    kruskal_dunn,
    metric_summary,
    rank_biserial_paired,
)


def hand_ranks(values: list[float]) -> list[float]:
    """Mid-ranks: rank = #(smaller) + (#(equal) + 1) / 2."""
    return [sum(w < v for w in values) + (sum(w == v for w in values) + 1) / 2 for v in values]


def tie_sum(values: list[float]) -> float:
    return sum(values.count(v) ** 3 - values.count(v) for v in set(values))


# ---------------------------------------------------------------- asterisks


@pytest.mark.parametrize(
    ("p", "mark"),
    [
        (1.0, "ns"),
        (0.05, "ns"),
        (0.0499999, "*"),
        (0.01, "*"),
        (0.0099999, "**"),
        (0.001, "**"),
        (0.000999, "***"),
        (0.0, "***"),
        (math.nan, "n/a"),
    ],
)
def test_stars_boundaries(p, mark):
    assert stats.stars(p) == mark


# ---------------------------------------------------------------- Kruskal-Wallis + Dunn

GROUPS = {
    "none": [12.0, 15.0, 15.0, 18.0, 21.0, 22.0],
    "simple": [9.0, 11.0, 15.0, 13.0, 10.0],
    "auto": [4.0, 6.0, 9.0, 5.0, 7.0, 9.0, 3.0],
}


def test_kruskal_dunn_against_hand_computation():
    names = list(GROUPS)
    pooled = [v for m in names for v in GROUPS[m]]
    n = len(pooled)
    ranks = hand_ranks(pooled)
    sizes = [len(GROUPS[m]) for m in names]
    starts = [0, sizes[0], sizes[0] + sizes[1]]
    mean_rank = {m: sum(ranks[s : s + k]) / k for m, s, k in zip(names, starts, sizes, strict=True)}
    ties = tie_sum(pooled)
    h = (
        12 / (n * (n + 1)) * sum(mean_rank[m] ** 2 * len(GROUPS[m]) for m in names) - 3 * (n + 1)
    ) / (1 - ties / (n**3 - n))
    p_h = math.exp(-h / 2)  # chi² survival function with 2 degrees of freedom

    res = kruskal_dunn(GROUPS)
    assert res.statistic == pytest.approx(h, rel=1e-12)
    assert res.p == pytest.approx(p_h, rel=1e-10)
    assert res.df == 2 and res.n == n
    assert res.effect_size == pytest.approx(h / (n - 1), rel=1e-12)
    assert res.stars == stats.stars(p_h)

    assert [(pw.a, pw.b) for pw in res.pairwise] == [
        ("none", "simple"),
        ("none", "auto"),
        ("simple", "auto"),
    ]
    for pw in res.pairwise:
        na, nb = len(GROUPS[pw.a]), len(GROUPS[pw.b])
        se = math.sqrt((n * (n + 1) / 12 - ties / (12 * (n - 1))) * (1 / na + 1 / nb))
        z = abs(mean_rank[pw.a] - mean_rank[pw.b]) / se
        p_raw = math.erfc(z / math.sqrt(2))
        assert pw.p_adjusted == pytest.approx(min(1.0, 3 * p_raw), rel=1e-10)
        assert pw.statistic == pytest.approx(mean_rank[pw.a] - mean_rank[pw.b], rel=1e-12)
        assert pw.effect_size == pytest.approx(
            sum((x > y) - (x < y) for x in GROUPS[pw.a] for y in GROUPS[pw.b]) / (na * nb)
        )
    # none vs simple is far from significant, with Bonferroni capping at 1 it must stay <= 1.
    assert all(0.0 <= pw.p_adjusted <= 1.0 for pw in res.pairwise)


@pytest.mark.parametrize("case", range(40))
def test_rank_tests_equal_scipy_and_scikit_posthocs(case):
    """rank_tests against the libraries it replaces: scipy.stats.kruskal and
    scikit_posthocs.posthoc_dunn(p_adjust="bonferroni"), on random groups of 2-5 modes,
    unequal sizes, with and without ties."""
    import pandas as pd
    from scipy import stats as ss

    rng = np.random.default_rng(case)
    k = int(rng.integers(2, 6))
    sizes = [int(v) for v in rng.integers(1, 25, size=k)]
    while sum(sizes) < 3:
        sizes[0] += 1

    def draw(m: int) -> np.ndarray:  # odd cases: small integers, many ties
        return rng.integers(0, 6, size=m).astype(float) if case % 2 else rng.normal(size=m)

    groups = {f"m{i}": draw(m) + 0.3 * i for i, m in enumerate(sizes)}
    pooled = np.concatenate(list(groups.values()))  # not all equal: the groups are offset
    ranks, counts = stats.average_ranks(pooled)
    np.testing.assert_array_equal(ranks, ss.rankdata(pooled))
    assert counts.sum() == pooled.size
    h, p, mean, p_adj = stats.rank_tests(sizes, pooled)
    ref = ss.kruskal(*groups.values())
    assert h == pytest.approx(ref.statistic, rel=1e-12)
    assert p == pytest.approx(ref.pvalue, rel=1e-9, abs=1e-300)
    frame = pd.DataFrame({"v": pooled, "g": np.repeat(list(groups), sizes)})
    dunn = scikit_posthocs.posthoc_dunn(frame, val_col="v", group_col="g", p_adjust="bonferroni")
    want = [float(dunn.loc[a, b]) for a, b in itertools.combinations(groups, 2)]
    np.testing.assert_allclose(p_adj, want, rtol=1e-9, atol=1e-300)
    split = np.split(ranks, np.cumsum(sizes)[:-1])
    np.testing.assert_allclose(mean, [float(np.mean(r)) for r in split], rtol=1e-15)


def test_kruskal_degenerate_cases():
    with pytest.raises(DataError, match="at least 2 modes"):
        kruskal_dunn({"none": [1.0, 2.0], "simple": [], "auto": [math.nan]})
    res = kruskal_dunn({"none": [3.0, 3.0], "simple": [3.0], "auto": [3.0, 3.0, 3.0]})
    assert res.p == 1.0 and math.isnan(res.statistic) and res.stars == "ns"
    assert "identical" in res.note
    assert all(pw.p_adjusted == 1.0 for pw in res.pairwise)
    res = kruskal_dunn({"none": [1.0, 2.0, math.nan], "simple": [3.0, 4.0], "auto": []})
    assert res.n == 4 and res.df == 1
    assert "1 NaN" in res.note and "auto" in res.note


# ---------------------------------------------------------------- Friedman + Wilcoxon


def hand_friedman(table: list[list[float]]) -> tuple[float, float]:
    n, k = len(table), len(table[0])
    rank_sums = [0.0] * k
    ties = 0.0
    for row in table:
        for j, r in enumerate(hand_ranks(row)):
            rank_sums[j] += r
        ties += tie_sum(row)
    chi2 = (12 / (n * k * (k + 1)) * sum(r * r for r in rank_sums) - 3 * n * (k + 1)) / (
        1 - ties / (n * (k**3 - k))
    )
    return chi2, math.exp(-chi2 / 2)  # df = 2


@pytest.mark.parametrize(
    "table",
    [
        [[1.0, 2.0, 3.0], [2.0, 3.0, 1.0], [1.5, 2.5, 3.5], [0.2, 0.9, 0.5]],
        [[1.0, 1.0, 3.0], [2.0, 3.0, 3.0], [1.5, 2.5, 3.5], [4.0, 0.9, 4.0], [2.0, 1.0, 3.0]],
    ],
)
def test_friedman_against_hand_ranks(table):
    chi2, p = hand_friedman(table)
    res = friedman_wilcoxon(table, ["none", "simple", "auto"])
    assert res.statistic == pytest.approx(chi2, rel=1e-12)
    assert res.p == pytest.approx(p, rel=1e-10)
    assert res.effect_size == pytest.approx(chi2 / (len(table) * 2), rel=1e-12)
    assert res.n == len(table) and res.df == 2


def exact_wilcoxon_p(a: list[float], b: list[float]) -> float:
    """Two-sided exact signed-rank p by enumerating all 2^n sign assignments."""
    d = [x - y for x, y in zip(a, b, strict=True)]
    ranks = hand_ranks([abs(v) for v in d])
    t_obs = sum(r for r, v in zip(ranks, d, strict=True) if v > 0)
    dist = [
        sum(r for r, s in zip(ranks, signs, strict=True) if s)
        for signs in itertools.product([0, 1], repeat=len(d))
    ]
    lower = sum(t <= t_obs for t in dist) / len(dist)
    upper = sum(t >= t_obs for t in dist) / len(dist)
    return min(1.0, 2 * min(lower, upper))


def test_wilcoxon_posthoc_exact_and_bonferroni():
    rng = random.Random(3)
    base = [rng.uniform(0, 10) for _ in range(9)]
    cols = [
        [v + rng.uniform(-1, 1) for v in base],
        [v + 1.3 + rng.uniform(-1, 1) for v in base],
        [v + 4.0 + rng.uniform(-1, 1) for v in base],
    ]
    table = [list(r) for r in zip(*cols, strict=True)]
    res = friedman_wilcoxon(table, ["none", "simple", "auto"])
    for pw, (i, j) in zip(res.pairwise, [(0, 1), (0, 2), (1, 2)], strict=True):
        assert (pw.a, pw.b) == (["none", "simple", "auto"][i], ["none", "simple", "auto"][j])
        p = exact_wilcoxon_p(cols[i], cols[j])
        assert pw.p_adjusted == pytest.approx(min(1.0, 3 * p), rel=1e-10)
        assert pw.effect_size == pytest.approx(rank_biserial_paired(cols[i], cols[j]))
    # auto is larger than none in every block: exact p = 2 / 2^9, rank-biserial = -1.
    assert res.pairwise[1].p_adjusted == pytest.approx(3 * 2 / 2**9)
    assert res.pairwise[1].effect_size == -1.0


def test_friedman_degenerate_cases():
    res = friedman_wilcoxon([[1.0, 2.0], [2.0, 3.0]], ["none", "auto"])
    assert math.isnan(res.p) and res.stars == "n/a" and ">= 3 modes" in res.note
    res = friedman_wilcoxon([[2.0, 2.0, 2.0], [5.0, 5.0, 5.0]], ["a", "b", "c"])
    assert res.p == 1.0 and math.isnan(res.statistic) and "tied" in res.note
    res = friedman_wilcoxon(
        [[1.0, 2.0, 3.0], [math.nan, 1.0, 2.0], [3.0, 1.0, 2.0], [1.0, 3.0, 2.0]], ["a", "b", "c"]
    )
    assert res.n == 3 and "1 incomplete" in res.note
    with pytest.raises(DataError, match="shape"):
        friedman_wilcoxon([[1.0, 2.0]], ["a", "b", "c"])


# ---------------------------------------------------------------- effect sizes


def test_effect_sizes_hand_values():
    assert cliffs_delta([1, 2, 3], [2, 2]) == 0.0
    assert cliffs_delta([3, 4], [1, 2, 3]) == pytest.approx(5 / 6)
    assert rank_biserial_paired([2, 1, 5, 4], [1, 3, 2, 4]) == pytest.approx((1 + 3 - 2) / 6)
    assert rank_biserial_paired([1, 2], [1, 2]) == 0.0
    assert epsilon_squared(9.0, 10) == pytest.approx(1.0)
    assert kendalls_w(8.0, 4, 3) == pytest.approx(1.0)


# ---------------------------------------------------------------- long-form rows


def make_rows(seed: int = 0) -> list[dict[str, object]]:
    rng = np.random.default_rng(seed)
    rows: list[dict[str, object]] = []
    for task in (1, 2):
        for participant in ("P1", "P2", "P3", "P4"):
            for path in range(3):
                for shift, mode in enumerate(("none", "simple", "auto")):
                    rows.append(
                        {
                            "participant": participant,
                            "task": task,
                            "mode": mode,
                            "path": path,
                            "path_error": float(rng.normal(10 - 3 * shift, 1)),
                            "ldlj": float(rng.normal(-8, 1)),
                        }
                    )
    return rows


def test_summarise_matches_grouped_calls_and_row_order():
    rows = make_rows()
    s = metric_summary(rows, 2, "path_error")
    mine = [r for r in rows if r["task"] == 2]
    groups = {m: [r["path_error"] for r in mine if r["mode"] == m] for m in stats.DEFAULT_MODES}
    assert s.kruskal == kruskal_dunn(groups)
    blocks = sorted({(r["participant"], r["path"]) for r in mine})
    table = [
        [
            next(
                r["path_error"]
                for r in mine
                if (r["participant"], r["path"]) == b and r["mode"] == m
            )
            for m in stats.DEFAULT_MODES
        ]
        for b in blocks
    ]
    assert s.friedman == friedman_wilcoxon(table, stats.DEFAULT_MODES)
    for g in s.groups:
        q1, med, q3 = np.percentile(groups[g.mode], [25, 50, 75])
        assert (g.n, g.median, g.q1, g.q3) == (12, med, q1, q3)
    assert (s.task, s.metric) == ("2", "path_error")
    shuffled = rows[::-1]
    assert metric_summary(shuffled, "2", "path_error") == s


def test_analyse_every_task_and_metric():
    out = stats.analyse(make_rows(), ["path_error", "ldlj"])
    assert [(s.task, s.metric) for s in out] == [
        ("1", "path_error"),
        ("1", "ldlj"),
        ("2", "path_error"),
        ("2", "ldlj"),
    ]
    # path error drops by 3 per mode with sd 1: both tests see it.
    assert out[0].kruskal.p < 0.001 and out[0].friedman.p < 0.001


def test_summarise_bad_rows():
    rows = make_rows()
    with pytest.raises(DataError, match="more than once"):
        metric_summary(rows + [dict(rows[0])], 1, "path_error")
    with pytest.raises(DataError, match="completion_time"):
        metric_summary(rows, 1, "completion_time")
    with pytest.raises(DataError, match="at least 2 modes"):
        metric_summary([r for r in rows if r["mode"] == "auto"], 1, "path_error")
    with pytest.raises(DataError, match="participant, task, mode, path"):
        metric_summary([{"task": 1, "mode": "auto"}], 1, "ldlj")


def test_summarise_nan_values_are_counted():
    rows = make_rows()
    rows[0]["path_error"] = math.nan  # task 1, P1, trial 0, none
    rows[1]["path_error"] = None  # task 1, P1, trial 0, simple
    s = metric_summary(rows, 1, "path_error")
    assert s.kruskal.n == 34 and "2 NaN" in s.kruskal.note
    assert s.friedman.n == 11 and "1 incomplete" in s.friedman.note
    assert s.groups[0].n == 11


def test_within_false_leaves_out_only_the_friedman_tests():
    rows = make_rows(2)
    full = metric_summary(rows, 1, "path_error")
    lean = metric_summary(rows, 1, "path_error", within=False)
    assert lean.kruskal == full.kruskal and lean.groups == full.groups
    assert math.isnan(lean.friedman.p) and lean.friedman.pairwise == ()
    assert "not run" in lean.friedman.note and math.isfinite(full.friedman.p)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 7, 8, 20, 41])
def test_quartiles_are_numpy_percentile_bit_for_bit(n):
    rng = np.random.default_rng(n)
    for v in (rng.normal(size=n), rng.integers(0, 3, size=n).astype(float), np.full(n, 2.5)):
        want = np.percentile(v, [25.0, 50.0, 75.0])
        assert stats.quartiles(v) == tuple(float(w) for w in want)
