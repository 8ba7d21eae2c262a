"""The LfD paths of a study and their cache (Sec. II, Fig. 2 and 6).

For each bundled path the LfD pipeline runs four times: exact deep IRL (whose greedy
policy, through :func:`cosurg.planning.plan_from_demonstration`, gives the planned
path the autonomy follows), exact linear IRL, and the sampled runs of both
(Algorithm 1; their learning curves are Fig. 6). :class:`LearnedPath` holds the
result with one name per quantity; the study report reads it as it is.

The cache holds one ``lfd-<sha256>.npz`` per path, keyed by the SHA-256 of everything
the result depends on (demonstration bytes, IRL configuration, episode counts, grid,
seed, package version and :data:`CACHE_FORMAT`), written atomically (temporary file
+ rename). Entries of an older format have another key and are never read; an entry
under the current key that is unreadable is recomputed.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cosurg import __version__
from cosurg.errors import DataError
from cosurg.lfd import IRLHistory, IRLSummary
from cosurg.planning import SmoothingComparison

if TYPE_CHECKING:
    from cosurg.study.protocol import StudyConfig

__all__ = [
    "CACHE_FORMAT",
    "IRL_RUNS",
    "IRLRun",
    "LearnedPath",
    "cache_file",
    "cache_key",
    "learn_path",
    "learn_paths",
    "load_cache",
    "missing_paths",
    "run_irl",
    "save_cache",
]

FloatArray = NDArray[np.float64]

CACHE_FORMAT = "cosurg.lfd-cache/2"
"""Format of a cache entry; 1 was the untyped layout before issue 8."""

IRL_RUNS: tuple[tuple[str, str], ...] = (
    ("deep", "exact"),
    ("deep", "sampled"),
    ("linear", "sampled"),
    ("linear", "exact"),
)
"""The four IRL runs of a path as (algo, estimator), longest first (load balancing)."""


@dataclass(frozen=True, eq=False)
class IRLRun:
    """One IRL run: its evaluation (Sec. V-A) and its learning history (Fig. 6)."""

    summary: IRLSummary
    history: IRLHistory


@dataclass(frozen=True, eq=False)
class LearnedPath:
    """The LfD result for one bundled path.

    Attributes:
        index: bundled path 1..4 (the paper's "trial 1..4").
        cache_key: SHA-256 of the inputs (hex).
        reference_mm: (M, 3) the demonstration, shown to the operator [mm].
        raw_mm: (K, 3) greedy rollout of the exact deep policy through cell centres [mm].
        planned_mm: (L, 3) the smoothed path the autonomy follows [mm].
        reached: whether the rollout reached the target cell.
        curvature: minimum curvature radii [mm] of the three smoothing variants.
        exact: ``"deep"``, ``"linear"`` -> the exact-estimator run.
        sampled: ``"deep"``, ``"linear"`` -> the sampled-estimator run (Algorithm 1).
    """

    index: int
    cache_key: str
    reference_mm: FloatArray
    raw_mm: FloatArray
    planned_mm: FloatArray
    reached: bool
    curvature: SmoothingComparison
    exact: Mapping[str, IRLRun]
    sampled: Mapping[str, IRLRun]

    def runs(self, estimator: str) -> Mapping[str, IRLRun]:
        """``exact`` or ``sampled`` runs by algorithm."""
        return self.exact if estimator == "exact" else self.sampled


def cache_key(index: int, config: StudyConfig) -> str:
    """SHA-256 (hex) of everything the LfD result of bundled path ``index`` depends on."""
    from cosurg.demos import load_bundled
    from cosurg.lfd import GridMDP

    demo = load_bundled(index)
    mdp = GridMDP()
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(demo.t, "<f8").tobytes())
    h.update(np.ascontiguousarray(demo.positions, "<f8").tobytes())
    inputs = {
        "format": CACHE_FORMAT,
        "version": __version__,
        "irl": config.irl.to_dict(),
        "curve_episodes": [config.curve_episodes_deep, config.curve_episodes_linear],
        "grid_shape": list(mdp.grid.shape),
        "workspace": [list(mdp.grid.workspace.lo), list(mdp.grid.workspace.hi)],
        "connectivity": mdp.connectivity,
        "seed": config.seed,
    }
    h.update(json.dumps(inputs, sort_keys=True).encode())
    return h.hexdigest()


@dataclass(frozen=True, eq=False)
class _RunOut:
    """What one IRL run sends back from a worker; the exact deep run also plans."""

    run: IRLRun
    plan: tuple[FloatArray, FloatArray, FloatArray, bool, SmoothingComparison] | None = None


def run_irl(index: int, algo: str, estimator: str, config: StudyConfig) -> _RunOut:
    """One IRL run on bundled path ``index``; the exact deep run also plans the path.

    Raises:
        DataError: the exact deep policy does not reach the target.
    """
    from cosurg.demos import load_bundled
    from cosurg.lfd import learn
    from cosurg.planning import compare_smoothing, plan_from_demonstration

    demo = load_bundled(index)
    if (algo, estimator) == ("deep", "exact"):
        done, plan = plan_from_demonstration(
            demo.positions, config.irl, config.seed, algo="deep", name=f"bundled path {index}"
        )
        curvature = SmoothingComparison(*(float(x) for x in compare_smoothing(plan.raw_mm)))
        planned = (
            np.array(demo.positions, dtype=np.float64),
            np.asarray(plan.raw_mm, dtype=np.float64),
            np.asarray(plan.smooth_mm, dtype=np.float64),
            bool(plan.reached),
            curvature,
        )
        return _RunOut(IRLRun(done.summary, done.result.history), planned)
    cfg = config.irl
    if estimator == "sampled":
        episodes = config.curve_episodes_deep if algo == "deep" else config.curve_episodes_linear
        cfg = replace(cfg, estimator="sampled", episodes=episodes)
    done = learn(demo.positions, algo, cfg, seed=config.seed)
    return _RunOut(IRLRun(done.summary, done.result.history))


def _assemble(index: int, key: str, runs: Mapping[tuple[str, str], _RunOut]) -> LearnedPath:
    plan = runs["deep", "exact"].plan
    assert plan is not None
    reference, raw, planned, reached, curvature = plan
    return LearnedPath(
        index=index,
        cache_key=key,
        reference_mm=reference,
        raw_mm=raw,
        planned_mm=planned,
        reached=reached,
        curvature=curvature,
        exact={a: runs[a, "exact"].run for a in ("deep", "linear")},
        sampled={a: runs[a, "sampled"].run for a in ("deep", "linear")},
    )


# --------------------------------------------------------------------------- cache
def cache_file(cache_dir: str | Path, key: str) -> Path:
    """The cache entry of ``key`` in ``cache_dir``."""
    return Path(cache_dir) / f"lfd-{key}.npz"


def save_cache(path: Path, lp: LearnedPath) -> None:
    """Write ``lp`` to ``path`` atomically."""
    meta = {
        "format": CACHE_FORMAT,
        "index": lp.index,
        "cache_key": lp.cache_key,
        "reached": lp.reached,
        "curvature": lp.curvature._asdict(),
        "summaries": {
            f"{est}.{algo}": lp.runs(est)[algo].summary.to_dict() for algo, est in IRL_RUNS
        },
    }
    arrays: dict[str, Any] = {
        f"history.{est}.{algo}": lp.runs(est)[algo].history.to_array() for algo, est in IRL_RUNS
    }
    arrays.update(
        meta=np.array(json.dumps(meta)),
        reference_mm=lp.reference_mm,
        raw_mm=lp.raw_mm,
        planned_mm=lp.planned_mm,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    with tmp.open("wb") as f:
        np.savez(f, **arrays)
    os.replace(tmp, path)  # atomic: a killed run leaves no half-written cache entry


def load_cache(path: Path, key: str) -> LearnedPath | None:
    """The entry at ``path`` if it is one of :data:`CACHE_FORMAT` for ``key``, else None."""
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            if meta.get("format") != CACHE_FORMAT or meta.get("cache_key") != key:
                return None

            def run(est: str, algo: str) -> IRLRun:
                return IRLRun(
                    IRLSummary.from_dict(algo, meta["summaries"][f"{est}.{algo}"]),
                    IRLHistory.from_array(z[f"history.{est}.{algo}"]),
                )

            return LearnedPath(
                index=int(meta["index"]),
                cache_key=key,
                reference_mm=z["reference_mm"],
                raw_mm=z["raw_mm"],
                planned_mm=z["planned_mm"],
                reached=bool(meta["reached"]),
                curvature=SmoothingComparison(
                    **{k: float(v) for k, v in meta["curvature"].items()}
                ),
                exact={a: run("exact", a) for a in ("deep", "linear")},
                sampled={a: run("sampled", a) for a in ("deep", "linear")},
            )
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile, DataError):
        return None  # missing, unreadable or damaged: recompute


# --------------------------------------------------------------------------- learning
Submit = Callable[..., Any]
"""``submit(fn, *args) -> future`` of an executor (``.result()`` gives the value)."""


def learn_paths(
    config: StudyConfig,
    cache_dir: str | Path | None,
    submit: Submit | None = None,
    on_run: Callable[[], None] | None = None,
) -> dict[int, LearnedPath]:
    """:class:`LearnedPath` of every path of the study, from the cache where it has them.

    Args:
        config: the study configuration (its paths, IRL settings and seed).
        cache_dir: the cache folder; None disables the cache.
        submit: runs the uncached IRL runs, e.g. an executor's ``submit``; None runs
            them here, one after the other.
        on_run: called after each IRL run (a progress bar).

    Raises:
        DataError: an exact deep policy does not reach the target (no path to plan).
    """
    keys = {i: cache_key(i, config) for i in config.paths}
    out: dict[int, LearnedPath] = {}
    if cache_dir is not None:
        for i, key in keys.items():
            cached = load_cache(cache_file(cache_dir, key), key)
            if cached is not None:
                out[i] = cached
    todo = [(i, algo, est) for algo, est in IRL_RUNS for i in config.paths if i not in out]
    results: Iterator[_RunOut]
    if submit is None:
        results = (run_irl(i, a, e, config) for i, a, e in todo)
    else:
        futures = [submit(run_irl, i, a, e, config) for i, a, e in todo]
        results = (f.result() for f in futures)
    runs: dict[int, dict[tuple[str, str], _RunOut]] = {i: {} for i, _, _ in todo}
    for (i, algo, est), res in zip(todo, results, strict=True):
        runs[i][algo, est] = res
        if on_run is not None:
            on_run()
    for i, r in runs.items():
        out[i] = _assemble(i, keys[i], r)
        if cache_dir is not None:
            save_cache(cache_file(cache_dir, keys[i]), out[i])
    return {i: out[i] for i in config.paths}


def missing_paths(config: StudyConfig, cache_dir: str | Path | None) -> list[int]:
    """The paths of the study that the cache does not hold (all, without a cache)."""
    if cache_dir is None:
        return list(config.paths)
    out = []
    for i in config.paths:
        key = cache_key(i, config)
        if load_cache(cache_file(cache_dir, key), key) is None:
            out.append(i)
    return out


def learn_path(index: int, config: StudyConfig, cache_dir: str | Path | None = None) -> LearnedPath:
    """The LfD result for bundled path ``index``, from the cache if it holds it.

    Raises:
        DataError: the deep policy does not reach the target (no path to plan).
    """
    return learn_paths(replace(config, paths=(index,)), cache_dir)[index]
