"""Statistics of the user study across its modes (paper Sec. V-B, Fig. 8).

The modes are the paper's three (:data:`DEFAULT_MODES`) unless a study adds more
(``StudyConfig.modes``); every test runs over all the modes it is given.

For each task and metric:

- **Kruskal-Wallis** across the modes on all trials (the paper's analysis), with
  **Dunn's multiple comparisons**, Bonferroni-adjusted, the adjustment of GraphPad
  Prism's "Dunn's multiple comparisons test": the formulas of ``scipy.stats.kruskal``
  and ``scikit_posthocs.posthoc_dunn(..., p_adjust="bonferroni")`` from one ranking
  (:func:`rank_tests`; tested against both libraries). Effect sizes:
  epsilon² = H / ((n² - 1)/(n + 1)) overall, Cliff's delta per pair.
- **Friedman** for the within-subject design, blocks being the (participant, path) pairs
  measured under every mode, with **Wilcoxon signed-rank** post-hoc tests (two-sided,
  ``zero_method="wilcox"``, scipy's ``method="auto"``; Bonferroni: p × number of pairs,
  capped at 1). Effect sizes: Kendall's W overall, matched-pairs rank-biserial per pair.
  Summary-only studies, whose findings use Kruskal-Wallis and Dunn only, leave it out
  (``within=False``: a Friedman result with ``p = nan`` and the note
  "not run").
- Medians and interquartile ranges per mode (``numpy.percentile``'s linear interpolation,
  :func:`quartiles`).

Effect-size signs: for a pair (a, b), positive means a tends to be larger than b.

Input is a long-form table: an iterable of mappings (e.g. dicts, ``sqlite3.Row``) with the
keys ``participant``, ``task``, ``mode``, ``path`` (the bundled path, the paper's
"trial 1..4") and one key per metric. Task and
participant labels are compared as strings. NaN or None metric values (a trial that
never reached the target) are left out and counted in the result's ``note``.

Degenerate input: fewer than two modes with data raises :class:`~cosurg.errors.DataError`.
If all values are identical no rank test is possible; the result then carries
``statistic = nan``, ``p = 1.0`` and a note. A Friedman test that cannot be run (fewer
than three modes or two complete blocks) carries ``p = nan`` and a note.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from itertools import combinations
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import special
from scipy import stats as ss

from cosurg.errors import DataError

__all__ = [
    "DEFAULT_MODES",
    "GroupSummary",
    "MetricSummary",
    "PairwiseResult",
    "TestResult",
    "analyse",
    "cliffs_delta",
    "epsilon_squared",
    "friedman_wilcoxon",
    "kendalls_w",
    "kruskal_dunn",
    "rank_biserial_paired",
    "stars",
    "metric_summary",
]

DEFAULT_MODES: tuple[str, ...] = ("none", "simple", "auto")
"""The paper's three modes (Table I), in table order."""

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class GroupSummary:
    """Descriptive statistics of one mode: n, median and quartiles (IQR = q3 - q1)."""

    mode: str
    n: int
    median: float
    q1: float
    q3: float


@dataclass(frozen=True)
class PairwiseResult:
    """One post-hoc comparison of modes ``a`` and ``b``.

    ``statistic`` is the mean-rank difference a - b for Dunn (as Prism reports it) and
    W = min(W+, W-) for Wilcoxon. ``effect_size`` is Cliff's delta (Dunn) or the
    matched-pairs rank-biserial correlation (Wilcoxon), in [-1, 1], > 0 when a > b.
    """

    a: str
    b: str
    statistic: float
    p_adjusted: float
    stars: str
    effect_size: float


@dataclass(frozen=True)
class TestResult:
    """An omnibus rank test with its post-hoc comparisons.

    ``n`` counts observations (Kruskal-Wallis) or complete blocks (Friedman).
    ``effect_size`` is epsilon² (Kruskal-Wallis) or Kendall's W (Friedman).
    """

    __test__ = False  # not a pytest test class, despite the name

    test: str
    posthoc: str
    statistic: float
    df: int
    p: float
    stars: str
    n: int
    effect_size: float
    pairwise: tuple[PairwiseResult, ...]
    note: str = ""


@dataclass(frozen=True)
class MetricSummary:
    """Everything a report table needs for one (task, metric)."""

    task: str
    metric: str
    groups: tuple[GroupSummary, ...]
    kruskal: TestResult
    friedman: TestResult


def stars(p: float) -> str:
    """Significance marks as in the paper: *** p < 0.001, ** p < 0.01, * p < 0.05, else ns.

    Thresholds are strict (p = 0.05 is "ns"); a NaN p (test not run) gives "n/a".
    """
    if math.isnan(p):
        return "n/a"
    if p < 0.001:
        return "***"
    if p < 0.01:
        return "**"
    if p < 0.05:
        return "*"
    return "ns"


def epsilon_squared(h: float, n: int) -> float:
    """Epsilon² effect size of Kruskal-Wallis: H / ((n² - 1)/(n + 1)) = H / (n - 1)."""
    return h / ((n * n - 1) / (n + 1))


def kendalls_w(chi2: float, n_blocks: int, k: int) -> float:
    """Kendall's W of a Friedman test: chi² / (n_blocks (k - 1)), in [0, 1]."""
    return chi2 / (n_blocks * (k - 1))


def cliffs_delta(a: ArrayLike, b: ArrayLike) -> float:
    """Cliff's delta: (#(a_i > b_j) - #(a_i < b_j)) / (n_a n_b), in [-1, 1]."""
    x = np.asarray(a, dtype=np.float64)
    y = np.asarray(b, dtype=np.float64)
    sign = np.sign(x[:, None] - y[None, :])
    return float(np.mean(sign))


def rank_biserial_paired(a: ArrayLike, b: ArrayLike) -> float:
    """Matched-pairs rank-biserial correlation (W+ - W-) / (W+ + W-) of d = a - b.

    Zero differences are dropped (as ``zero_method="wilcox"``); ranks of |d| are averaged
    over ties. 0.0 if every difference is zero.
    """
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    d = d[d != 0.0]
    if d.size == 0:
        return 0.0
    r = ss.rankdata(np.abs(d))
    return float((np.sum(r[d > 0]) - np.sum(r[d < 0])) / np.sum(r))


def quartiles(values: FloatArray) -> tuple[float, float, float]:
    """``numpy.percentile(values, [25, 50, 75])`` (linear), step for step: ~4 µs here
    instead of ~220 µs a call (measured), 30 calls a study. values: (n,), n >= 1, no NaN."""
    x = np.sort(values)
    n = x.shape[0]
    out = []
    for q in (0.25, 0.5, 0.75):
        v = (n - 1) * q
        if v >= n - 1:
            out.append(float(x[-1]))
            continue
        i = math.floor(v)
        g = v - i
        a, d = float(x[i]), float(x[i + 1] - x[i])
        out.append(float(x[i + 1]) - d * (1.0 - g) if g >= 0.5 else a + d * g)
    return out[0], out[1], out[2]


def _summary(mode: str, values: FloatArray) -> GroupSummary:
    if values.size == 0:
        return GroupSummary(mode, 0, math.nan, math.nan, math.nan)
    q1, med, q3 = quartiles(values)
    return GroupSummary(mode, int(values.size), med, q1, q3)


def average_ranks(x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Ranks of x (ties get their average rank, as ``scipy.stats.rankdata``) and the
    size of each group of tied values, as floats ((n,), (n_distinct,))."""
    order = np.argsort(x, kind="mergesort")
    s = x[order]
    edges = np.flatnonzero(np.concatenate(([True], s[1:] != s[:-1], [True])))
    counts = np.diff(edges)
    ranks = np.empty(x.size)
    ranks[order] = np.repeat((edges[:-1] + edges[1:] + 1) * 0.5, counts)
    return ranks, counts.astype(np.float64)


def rank_tests(
    sizes: Sequence[int], pooled: FloatArray
) -> tuple[float, float, FloatArray, FloatArray]:
    """Kruskal-Wallis and Dunn's test (Bonferroni) from one ranking of the pooled values.

    The formulas of ``scipy.stats.kruskal`` (tie-corrected H, chi² survival) and of
    ``scikit_posthocs.posthoc_dunn(p_adjust="bonferroni")`` (Glantz's tie correction;
    p × number of pairs, capped at 1), computed directly: those two take ~2.6 ms and
    ~15 ms a call here (argument handling, a pandas frame; measured on 3 groups of 20)
    and a summary-only study makes 10 calls, for ~1.2 s of trials; this takes ~0.2 ms.
    tests/study/test_stats.py checks it against both libraries.

    Args:
        sizes: the k group sizes (each >= 1), in the order of ``pooled``.
        pooled: (sum(sizes),) the groups' values one after the other, not all equal.

    Returns:
        ``(H, p, mean_ranks (k,), p_adj)``; ``p_adj`` holds the pairs in
        ``itertools.combinations`` order.
    """
    n = int(pooled.size)
    ranks, t = average_ranks(pooled)
    tie_sum = float(np.sum(t**3 - t))
    bounds = np.cumsum([0, *sizes])
    ns = np.asarray(sizes, dtype=np.float64)
    sums = np.array([np.sum(ranks[bounds[i] : bounds[i + 1]]) for i in range(len(sizes))])
    h = 12.0 / (n * (n + 1)) * float(np.sum(sums**2 / ns)) - 3 * (n + 1)
    h /= 1.0 - tie_sum / (n**3 - n)
    p = float(special.chdtrc(len(sizes) - 1, h))
    mean = sums / ns
    pairs = np.array(list(combinations(range(len(sizes)), 2)), dtype=np.intp)
    i, j = pairs[:, 0], pairs[:, 1]
    z = np.abs(mean[i] - mean[j]) / np.sqrt(
        (n * (n + 1.0) / 12.0 - tie_sum / (12.0 * (n - 1))) * (1.0 / ns[i] + 1.0 / ns[j])
    )
    p_adj = np.minimum(2.0 * special.ndtr(-z) * float(i.size), 1.0)
    return float(h), p, mean, p_adj


def kruskal_dunn(groups: Mapping[str, ArrayLike]) -> TestResult:
    """Kruskal-Wallis across groups with Dunn's multiple comparisons (Bonferroni).

    Args:
        groups: mode -> (n_i,) values; NaNs are dropped, empty groups are left out.
            Pairs follow the mapping's order.

    Returns:
        The test, with one :class:`PairwiseResult` per pair of groups with data.

    Raises:
        DataError: fewer than two groups have data.
    """
    clean: dict[str, FloatArray] = {}
    dropped = 0
    for mode, vals in groups.items():
        v = np.asarray(vals, dtype=np.float64).ravel()
        dropped += int(np.count_nonzero(np.isnan(v)))
        v = v[~np.isnan(v)]
        if v.size:
            clean[mode] = v
    if len(clean) < 2:
        raise DataError(
            f"Kruskal-Wallis: need at least 2 modes with data, got {len(clean)} "
            f"({', '.join(clean) or 'none'}) out of {list(groups)}"
        )
    notes = []
    if dropped:
        notes.append(f"{dropped} NaN values left out")
    missing = [m for m in groups if m not in clean]
    if missing:
        notes.append(f"no data for {', '.join(missing)}")
    pooled = np.concatenate(list(clean.values()))
    n = int(pooled.size)
    pairs = list(combinations(clean, 2))
    df = len(clean) - 1
    name, posthoc = "Kruskal-Wallis", "Dunn (Bonferroni)"
    if np.ptp(pooled) == 0.0:
        notes.append("all values identical: no rank test possible, p reported as 1")
        pw = tuple(PairwiseResult(a, b, 0.0, 1.0, "ns", 0.0) for a, b in pairs)
        return TestResult(name, posthoc, math.nan, df, 1.0, "ns", n, math.nan, pw, "; ".join(notes))
    h, p, mean, p_adj = rank_tests([v.size for v in clean.values()], pooled)
    index = {m: i for i, m in enumerate(clean)}
    pw = tuple(
        PairwiseResult(
            a,
            b,
            float(mean[index[a]] - mean[index[b]]),
            float(p_adj[q]),
            stars(float(p_adj[q])),
            cliffs_delta(clean[a], clean[b]),
        )
        for q, (a, b) in enumerate(pairs)
    )
    return TestResult(
        name,
        posthoc,
        float(h),
        df,
        float(p),
        stars(float(p)),
        n,
        epsilon_squared(float(h), n),
        pw,
        "; ".join(notes),
    )


_FRIEDMAN = ("Friedman", "Wilcoxon signed-rank (Bonferroni)")  # the test, its post-hoc


def _friedman_not_run(k: int, n: int, note: str) -> TestResult:
    """The Friedman result of k modes and n blocks when it is not run: p = nan, no pairs."""
    return TestResult(*_FRIEDMAN, math.nan, k - 1, math.nan, "n/a", n, math.nan, (), note)


def friedman_wilcoxon(blocks: ArrayLike, modes: Sequence[str]) -> TestResult:
    """Friedman test over complete blocks with Wilcoxon signed-rank post-hoc tests.

    Args:
        blocks: (n_blocks, k) values, one row per block (participant, path), one column
            per mode; rows with any NaN are dropped.
        modes: the k mode names, in column order.

    Returns:
        The test; ``p = nan`` with a note when it cannot be run (k < 3 or < 2 blocks).
    """
    x = np.asarray(blocks, dtype=np.float64)
    k = len(modes)
    if x.ndim != 2 or x.shape[1] != k:
        raise DataError(f"Friedman: expected blocks of shape (n, {k}), got {x.shape}")
    complete = ~np.any(np.isnan(x), axis=1)
    notes = []
    if not np.all(complete):
        notes.append(f"{int(np.count_nonzero(~complete))} incomplete blocks left out")
    x = x[complete]
    n = int(x.shape[0])
    name, posthoc = _FRIEDMAN
    pairs = list(combinations(range(k), 2))
    if k < 3 or n < 2:
        notes.append(f"needs >= 3 modes and >= 2 complete blocks, got {k} and {n}")
        return _friedman_not_run(k, n, "; ".join(notes))
    if np.all(np.ptp(x, axis=1) == 0.0):
        notes.append("all values tied within every block: no rank test possible, p reported as 1")
        pw = tuple(PairwiseResult(modes[i], modes[j], 0.0, 1.0, "ns", 0.0) for i, j in pairs)
        return TestResult(
            name, posthoc, math.nan, k - 1, 1.0, "ns", n, math.nan, pw, "; ".join(notes)
        )
    chi2, p = ss.friedmanchisquare(*x.T)
    results = []
    for i, j in pairs:
        if np.all(x[:, i] == x[:, j]):
            w, p_pair = 0.0, 1.0
        else:
            res = ss.wilcoxon(x[:, i], x[:, j], zero_method="wilcox", alternative="two-sided")
            w, p_pair = float(res.statistic), float(res.pvalue)
        p_pair = min(1.0, p_pair * len(pairs))
        results.append(
            PairwiseResult(
                modes[i], modes[j], w, p_pair, stars(p_pair), rank_biserial_paired(x[:, i], x[:, j])
            )
        )
    return TestResult(
        name,
        posthoc,
        float(chi2),
        k - 1,
        float(p),
        stars(float(p)),
        n,
        kendalls_w(float(chi2), n, k),
        tuple(results),
        "; ".join(notes),
    )


def _value(row: Mapping[str, Any], metric: str) -> float:
    try:
        v = row[metric]
    except (KeyError, IndexError):
        raise DataError(f"row {dict(row)!r}: no value for metric {metric!r}") from None
    return math.nan if v is None else float(v)


def metric_summary(
    rows: Iterable[Mapping[str, Any]],
    task: object,
    metric: str,
    modes: Sequence[str] = DEFAULT_MODES,
    *,
    within: bool = True,
) -> MetricSummary:
    """Medians, Kruskal-Wallis + Dunn and Friedman + Wilcoxon for one task and metric.

    Args:
        rows: long-form rows with keys participant, task, mode, path and ``metric``.
        task: the task label (compared as a string).
        metric: the metric key.
        modes: the modes to compare, in table order; rows of other modes are ignored.
        within: run Friedman + Wilcoxon (False: a result with ``p = nan``, "not run").

    Raises:
        DataError: a row lacks a key, a (participant, mode, path) appears twice in the
            task, or fewer than two modes have data.
    """
    values: dict[str, list[float]] = {m: [] for m in modes}
    cells: dict[tuple[str, str], dict[str, float]] = {}
    for row in rows:
        try:
            if str(row["task"]) != str(task) or str(row["mode"]) not in values:
                continue
            mode, block = str(row["mode"]), (str(row["participant"]), str(row["path"]))
        except (KeyError, IndexError) as e:
            raise DataError(
                f"row {dict(row)!r}: expected keys participant, task, mode, path ({e})"
            ) from None
        v = _value(row, metric)
        cell = cells.setdefault(block, {})
        if mode in cell:
            raise DataError(
                f"task {task!r}: participant {block[0]!r}, path {block[1]!r}, mode {mode!r} "
                "appears more than once"
            )
        cell[mode] = v
        values[mode].append(v)
    arrays = {m: np.asarray(v, dtype=np.float64) for m, v in values.items()}
    try:
        kw = kruskal_dunn(arrays)
    except DataError as e:
        raise DataError(f"task {task!r}, metric {metric!r}: {e}") from None
    if within:
        table = np.array([[c.get(m, math.nan) for m in modes] for c in cells.values()])
        fr = friedman_wilcoxon(table.reshape(-1, len(modes)), modes)
    else:
        fr = _friedman_not_run(len(modes), 0, "not run (within=False)")
    groups = tuple(_summary(m, a[~np.isnan(a)]) for m, a in arrays.items())
    return MetricSummary(str(task), metric, groups, kw, fr)


def analyse(
    rows: Iterable[Mapping[str, Any]],
    metrics: Sequence[str],
    modes: Sequence[str] = DEFAULT_MODES,
) -> tuple[MetricSummary, ...]:
    """:func:`metric_summary` for every task (in order of first appearance) and metric."""
    table = list(rows)
    try:
        tasks = list(dict.fromkeys(str(r["task"]) for r in table))
    except (KeyError, IndexError):
        raise DataError("rows: every row needs a 'task' key") from None
    return tuple(metric_summary(table, task, m, modes) for task in tasks for m in metrics)
