"""``cosurg sweep``: which readings of the paper make its findings appear (issue 11 §2).

The spec (TOML of dotted configuration paths) is read and checked by
:mod:`cosurg.study.sweep_spec`; the tables and the HTML summary are written by
:mod:`cosurg.study.sweep_output`.

**Running.** Each point runs K summary-only studies
(:func:`~cosurg.study.summary.run_summary_study`); study k of point p has the seed
``SeedSequence(seed, spawn_key=(p, k))`` (fresh participants and trials). The paths
are learned once per point's IRL settings with the sweep seed (cached by input hash
in ``OUT/cache``). Each finished study is written atomically to
``OUT/studies/pPPPP-sKKKK.json``; ``--resume`` runs only the missing ones, after
checking that ``OUT/manifest.json`` (points, seed, version) is the same; ``--studies``
may change (a larger K adds studies, a smaller one uses the first K).

**Outputs.** ``OUT/studies.parquet`` (``.csv`` without pyarrow): one row per study,
its per-study metrics, each finding's verdict and effect size; ``OUT/points.csv``:
per point and finding the fraction of studies reproducing it (Wilson 95 % CI) and
the mean effect size (95 % t CI); ``OUT/summary.html``, self-contained, with a plot
per axis.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from cosurg import __version__
from cosurg.errors import ConfigError, StoreError
from cosurg.study.findings import FINDINGS, FindingSpec
from cosurg.study.lock import FolderLock
from cosurg.study.protocol import StudyConfig
from cosurg.study.summary import StudySummary, StudyTask, run_summary_study
from cosurg.study.sweep_output import (
    aggregate,
    study_table,
    sweep_html,
    write_atomic,
    write_csv,
    write_table,
)
from cosurg.study.sweep_spec import Point, SweepSpec, fmt_value, get_field, load_base

__all__ = ["run_studies", "run_sweep", "study_seed"]

MANIFEST = "manifest.json"
STUDIES_DIR = "studies"


# ------------------------------------------------------------------ running
def study_seed(seed: int, point: int, study: int) -> int:
    """Seed of study k of point p: 63 bits of ``SeedSequence(seed, spawn_key=(p, k))``."""
    ss = np.random.SeedSequence(int(seed), spawn_key=(int(point), int(study)))
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))


def _key(point: int, study: int) -> str:
    return f"p{point:04d}-s{study:04d}"


def _summary_record(s: StudySummary, point: int, study: int) -> dict[str, Any]:
    return {
        "key": s.key,
        "point": point,
        "study": study,
        "seed": s.seed,
        "metrics": s.metrics,
        "verdicts": s.verdicts,
        "effects": s.effects,
        "wall_s": s.wall_s,
        "trials": list(s.trials),
    }


def _load_record(path: Path) -> dict[str, Any] | None:
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and "verdicts" in rec else None


def _call(call: tuple[Any, tuple[Any, ...]]) -> Any:
    fn, args = call
    return fn(*args)


class _Deferred:
    """A future of :class:`_Batch`: the first ``result()`` runs the whole batch."""

    def __init__(self, batch: _Batch, i: int) -> None:
        self._batch, self._i = batch, i

    def result(self) -> Any:
        return self._batch.result(self._i)


class _Batch:
    """``submit(fn, *args)`` for :func:`~cosurg.study.paths.learn_paths` on an executor:
    the calls are collected, then run together through ``executor.imap``."""

    def __init__(self, executor: Any, on_done: Any) -> None:
        self._ex, self._on_done = executor, on_done
        self._calls: list[tuple[Any, tuple[Any, ...]]] = []
        self._results: dict[int, Any] | None = None

    def submit(self, fn: Any, *args: Any) -> _Deferred:
        self._calls.append((fn, args))
        return _Deferred(self, len(self._calls) - 1)

    def result(self, i: int) -> Any:
        if self._results is None:
            self._results = {}
            for j, r in self._ex.imap(_call, self._calls):
                self._results[j] = r
                self._on_done()
        return self._results[i]


def _learn(config: StudyConfig, cache: Path, executor: Any, progress: bool) -> Any:
    """The study's learned paths, the uncached IRL runs on the executor."""
    from tqdm import tqdm

    from cosurg.study.paths import learn_paths, missing_paths

    n = 4 * len(missing_paths(config, cache))
    bar = tqdm(total=n, desc="IRL runs", unit="run", file=sys.stderr, disable=not progress or not n)
    with bar:
        batch = _Batch(executor, lambda: bar.update(1))
        return learn_paths(config, cache, batch.submit)


def run_studies(
    out: Path,
    kind: str,
    points: Sequence[Point],
    studies: int,
    seed: int,
    *,
    executor: str = "local",
    workers: int = 2,
    address: str | None = None,
    resume: bool = False,
    progress: bool = True,
    findings: Sequence[FindingSpec] = FINDINGS,
    extra: Mapping[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Run K summary-only studies per point, crash-safe; the records of all of them.

    Args:
        out: the output folder (locked while running).
        kind: ``sweep`` or ``power`` (recorded in the manifest).
        points: the configurations.
        studies: K per point.
        seed: the seed of every study seed (:func:`study_seed`) and of the IRL.
        executor, workers, address: where the studies run (:mod:`cosurg.study.executor`).
        resume: run only the studies not yet in ``out/studies`` (K may differ from the
            stored run's: more studies are added, fewer use the first K).
        progress: a progress bar on stderr.
        findings: the findings to decide.
        extra: more manifest entries that a resume must match.

    Returns:
        One record per study (point-major), as stored.

    Raises:
        StoreError: ``out`` holds a run and ``resume`` is False, or another process holds it.
        ConfigError: on resume, the manifest differs; a bad executor or Ray address.
    """
    from tqdm import tqdm

    from cosurg.study.executor import make_executor

    ex = make_executor(executor, workers, address)  # an unreachable cluster: before any work
    manifest = {
        "kind": kind,
        "version": __version__,
        "seed": int(seed),
        "studies": int(studies),
        "findings": [f.name for f in findings],
        "points": [{"label": pt.label, "config": pt.setup.to_dict()} for pt in points],
        **(extra or {}),
    }
    manifest = json.loads(json.dumps(manifest))
    with FolderLock(out):
        mpath = out / MANIFEST
        if mpath.exists():
            if not resume:
                raise StoreError(
                    f"{out}: a {kind} already exists here; pass --resume to continue it, "
                    "or choose another --out"
                )
            stored = json.loads(mpath.read_text())
            diff = sorted(
                k
                for k in set(stored) | set(manifest)
                if k not in ("studies", "spec") and stored.get(k) != manifest.get(k)
            )
            if diff:
                raise ConfigError(f"{mpath}: cannot resume, it differs in {', '.join(diff)}")
        # K may change on resume: study k's seed does not depend on K, so the stored
        # studies stay valid; a larger K runs the new ones, a smaller one uses the first K.
        write_atomic(mpath, json.dumps(manifest, indent=1))
        sdir = out / STUDIES_DIR
        sdir.mkdir(exist_ok=True)
        todo = [
            (pt, k)
            for pt in points
            for k in range(studies)
            if _load_record(sdir / f"{_key(pt.index, k)}.json") is None
        ]
        with ex:
            paths_of: dict[str, Any] = {}
            tasks = []
            for pt, k in todo:
                irl_cfg = replace(pt.setup.study, seed=int(seed))
                ck = json.dumps([irl_cfg.irl.to_dict(), irl_cfg.paths, irl_cfg.curve_episodes_deep,
                                 irl_cfg.curve_episodes_linear])  # fmt: skip
                if ck not in paths_of:
                    paths_of[ck] = _learn(irl_cfg, out / "cache", ex, progress)
                config = replace(pt.setup.study, seed=study_seed(seed, pt.index, k))
                tasks.append(
                    StudyTask(
                        _key(pt.index, k),
                        config,
                        paths_of[ck],
                        pt.setup.participants,
                        tuple(findings),
                    )  # fmt: skip
                )
            total = len(points) * studies
            bar = tqdm(
                total=total, initial=total - len(tasks), desc=f"{kind} studies", unit="study",
                file=sys.stderr, disable=not progress,
            )  # fmt: skip
            with bar:
                for i, summary in ex.imap(run_summary_study, tasks):
                    pt, k = todo[i]
                    rec = _summary_record(summary, pt.index, k)
                    write_atomic(sdir / f"{summary.key}.json", json.dumps(rec))
                    bar.update(1)
        records = []
        for pt in points:
            for k in range(studies):
                stored_rec = _load_record(sdir / f"{_key(pt.index, k)}.json")
                if stored_rec is None:
                    raise StoreError(f"{sdir}: study {_key(pt.index, k)} is missing or damaged")
                records.append(stored_rec)
    return records


def run_sweep(
    spec: SweepSpec,
    out: str | Path,
    *,
    executor: str = "local",
    workers: int = 2,
    address: str | None = None,
    resume: bool = False,
    progress: bool = True,
) -> dict[str, Path]:
    """Run a checked sweep and write its table, ``points.csv`` and ``summary.html``.

    Returns:
        ``table``, ``points``, ``html`` -> the files written.
    """
    import time

    t0 = time.perf_counter()
    o = Path(out)
    o.mkdir(parents=True, exist_ok=True)
    base = load_base(spec.path).to_dict()
    base_point = next((pt.index for pt in spec.points if pt.setup.to_dict() == base), None)
    records = run_studies(
        o, "sweep", spec.points, spec.studies, spec.seed, executor=executor, workers=workers,
        address=address, resume=resume, progress=progress,
        extra={"spec": spec.path.name, "base_point": base_point},
    )  # fmt: skip
    names = [f.name for f in FINDINGS]
    fields = list(dict.fromkeys(f for a in spec.axes for f in a.fields))
    columns = {
        pt.index: {f: fmt_value(get_field(pt.setup, f)) for f in fields} | {"label": pt.label}
        for pt in spec.points
    }
    table = write_table(study_table(records, columns), o / "studies")
    agg_rows = aggregate(records, names)
    points = write_csv([columns[r["point"]] | r for r in agg_rows], o / "points.csv")
    page_path = o / "summary.html"
    write_atomic(page_path, sweep_html(spec, agg_rows, names, time.perf_counter() - t0))
    return {"table": table, "points": points, "html": page_path}
