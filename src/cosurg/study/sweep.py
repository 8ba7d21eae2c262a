"""``cosurg sweep``: which readings of the paper make its findings appear (issue 11 §2).

A **spec** (TOML) names configuration fields by dotted path and the values to try:

.. code-block:: toml

    [sweep]
    studies = 20                     # K studies per point (--studies overrides)
    seed = 0                         # (--seed overrides)

    [base]                           # applied to every point
    "study.participants" = 5

    [[axis]]                         # one field, a list of values: a line plot
    name = "reference"
    field = "task.reference"
    values = ["planned", "demonstration"]

    [[axis]]                         # fields that change together: a line plot
    name = "period"
    fields = ["task.period_s", "task.shared.horizon"]
    values = [[0.01, 10], [0.001, 100]]

    [[axis]]                         # a grid of two fields: a heat-map
    name = "alphas"
    grid = { "task.shared.arbitration.alpha" = [0.2, 0.5], "participants.noise_scale" = [1, 4] }

Dotted paths start at ``study`` (:class:`~cosurg.study.protocol.StudyConfig`'s own
fields), ``task`` (its ``task_config``, :class:`~cosurg.task.TaskConfig`, e.g.
``task.shared.horizon``) or ``participants``
(:class:`~cosurg.study.summary.ParticipantModel`). Each axis varies its fields around
the base, the others keep their base values; points with the same resolved
configuration are run once. Every field, type, range and grid is checked before any
work (:class:`~cosurg.errors.ConfigError` naming the spec, the axis and the field).

**Running.** Each point runs K summary-only studies
(:func:`~cosurg.study.summary.run_summary_study`); study k of point p has the seed
``SeedSequence(seed, spawn_key=(p, k))`` (fresh participants and trials). The paths
are learned once per point's IRL settings with the sweep seed (cached by input hash
in ``OUT/cache``). Each finished study is written atomically to
``OUT/studies/pPPPP-sKKKK.json``; ``--resume`` runs only the missing ones, after
checking that ``OUT/manifest.json`` (points, seeds, version) is the same.

**Outputs.** ``OUT/studies.parquet`` (``.csv`` without pyarrow): one row per study,
its per-study metrics, each finding's verdict and effect size; ``OUT/points.csv``:
per point and finding the fraction of studies reproducing it (Wilson 95 % CI) and
the mean effect size (95 % t CI); ``OUT/summary.html``, self-contained, with a plot
per axis.
"""

from __future__ import annotations

import base64
import dataclasses
import html
import io
import json
import math
import os
import sys
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from itertools import product
from pathlib import Path
from typing import Any

import numpy as np

from cosurg import __version__
from cosurg.errors import ConfigError, StoreError
from cosurg.study.findings import FINDINGS, FindingSpec
from cosurg.study.lock import FolderLock
from cosurg.study.protocol import StudyConfig
from cosurg.study.summary import ParticipantModel, StudySummary, StudyTask, run_summary_study

__all__ = [
    "Axis",
    "Point",
    "SweepSpec",
    "aggregate",
    "load_spec",
    "run_studies",
    "run_sweep",
    "study_seed",
    "wilson",
]

ROOTS = ("study", "task", "participants")
MANIFEST = "manifest.json"
STUDIES_DIR = "studies"


# ------------------------------------------------------------------ dotted paths
@dataclass(frozen=True)
class Setup:
    """A whole point's configuration: the study and how its participants are drawn."""

    study: StudyConfig = dataclasses.field(default_factory=StudyConfig)
    participants: ParticipantModel = dataclasses.field(default_factory=ParticipantModel)

    def to_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps({"study": self.study.to_dict(), **_pm(self.participants)}))


def _pm(p: ParticipantModel) -> dict[str, Any]:
    return {"participants": dataclasses.asdict(p)}


def _steps(path: str) -> list[str]:
    """The attribute steps from a :class:`Setup` of a dotted path."""
    head, *rest = path.split(".")
    if head == "task":
        return ["study", "task_config", *rest]
    return [head, *rest]


def _hint(cls: type, name: str) -> Any:
    return typing.get_type_hints(cls)[name]


def _coerce(value: Any, hint: Any, where: str) -> Any:
    """``value`` (from TOML) as the field's type, or ConfigError naming ``where``."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if type(None) in args and value == "none":
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, where)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0] if errors else f"{where}: got {value!r}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{where}: expected one of {args}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected a list of {len(args)} values, got {value!r}")
        return tuple(
            _coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if hint in (str, bool):
        if not isinstance(value, hint):
            raise ConfigError(f"{where}: expected a {hint.__name__}, got {value!r}")
        return value
    if dataclasses.is_dataclass(hint):
        names = ", ".join(f.name for f in dataclasses.fields(hint))
        raise ConfigError(f"{where}: is a section; name one of its fields ({names})")
    raise ConfigError(f"{where}: this field cannot be swept (type {hint})")


def set_field(setup: Setup, path: str, value: Any, where: str = "") -> Setup:
    """``setup`` with the field at dotted ``path`` set (validated, as the dataclasses do).

    Raises:
        ConfigError: unknown field, wrong type, or a value its configuration rejects.
    """
    label = f"{where}{path}"
    parts = path.split(".")
    if parts[0] not in ROOTS or len(parts) < 2 or parts[:2] == ["study", "task_config"]:
        raise ConfigError(
            f"{label}: expected a dotted path to a field, starting with {', '.join(ROOTS)} "
            "(task.* is the study's task_config)"
        )
    steps = _steps(path)
    offset = len(steps) - len(parts)  # task.x is study.task_config.x

    def rebuild(obj: Any, i: int) -> Any:
        name = steps[i]
        fields = {f.name for f in dataclasses.fields(obj)}
        if name not in fields:
            at = ".".join(parts[: max(1, i - offset)])
            raise ConfigError(
                f"{label}: unknown field {name!r} (the fields of {at}: {', '.join(sorted(fields))})"
            )
        if i == len(steps) - 1:
            new = _coerce(value, _hint(type(obj), name), label)
        else:
            child = getattr(obj, name)
            if not dataclasses.is_dataclass(child):
                raise ConfigError(f"{label}: {name!r} is a value, not a section")
            new = rebuild(child, i + 1)
        try:
            return replace(obj, **{name: new})
        except ConfigError as e:
            raise ConfigError(f"{label} = {value!r}: {e}") from None
        except (TypeError, ValueError) as e:
            raise ConfigError(f"{label} = {value!r}: {e}") from None

    return rebuild(setup, 0)  # type: ignore[no-any-return]


def get_field(setup: Setup, path: str) -> Any:
    obj: Any = setup
    for s in _steps(path):
        obj = getattr(obj, s)
    return obj


# ------------------------------------------------------------------ the spec
@dataclass(frozen=True)
class Point:
    """One configuration of a sweep (its studies share it, with their own seeds)."""

    index: int
    setup: Setup
    label: str


@dataclass(frozen=True)
class Axis:
    """One axis: its fields, the value tuple of each step and the point each gives.

    ``kind`` is ``list`` (one field), ``linked`` (fields that change together) or
    ``grid`` (the product of the fields' values; ``shape`` is its size per field).
    """

    name: str
    kind: str
    fields: tuple[str, ...]
    values: tuple[tuple[Any, ...], ...]
    points: tuple[int, ...]
    shape: tuple[int, ...]


@dataclass(frozen=True)
class SweepSpec:
    """A checked sweep: its points (unique configurations) and axes."""

    path: Path
    studies: int
    seed: int
    base: Mapping[str, Any]
    points: tuple[Point, ...]
    axes: tuple[Axis, ...]


def _fmt(v: Any) -> str:
    return json.dumps(v) if isinstance(v, list | tuple) else str(v)


def _positive_int(v: Any, where: str, lo: int = 1) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ConfigError(f"{where}: expected an integer >= {lo}, got {v!r}")
    return v


def load_spec(path: str | Path, studies: int | None = None, seed: int | None = None) -> SweepSpec:
    """Read and check a sweep spec; every point's configuration is built here.

    Args:
        path: the TOML file.
        studies: K studies per point (overrides ``[sweep] studies``; default 10).
        seed: the sweep seed (overrides ``[sweep] seed``; default 0).

    Raises:
        ConfigError: unreadable TOML, an unknown key, field, type or value, an axis
            without values, or an empty grid; the message names the file and field.
    """
    p = Path(path)
    doc = _read_toml(p)
    k, s, setup = _head(p, doc, studies, seed)
    raw_axes = doc.get("axis", [])
    if not isinstance(raw_axes, list) or not raw_axes:
        raise ConfigError(f"{p}: no [[axis]]: a sweep needs at least one axis")
    points: list[Point] = []
    index: dict[str, int] = {}

    def point(st: Setup, label: str) -> int:
        key = json.dumps(st.to_dict(), sort_keys=True)
        if key not in index:
            index[key] = len(points)
            points.append(Point(len(points), st, label))
        return index[key]

    axes = []
    names: set[str] = set()
    for n, ax in enumerate(raw_axes):
        name = str(ax.get("name", f"axis{n + 1}"))
        where = f"{p}: axis {name!r}: "
        if name in names:
            raise ConfigError(f"{where}a second axis of this name")
        names.add(name)
        extra = set(ax) - {"name", "field", "fields", "values", "grid"}
        if extra:
            raise ConfigError(f"{where}unknown key(s) {sorted(extra)}")
        if "grid" in ax:
            grid = ax["grid"]
            if not isinstance(grid, dict) or not grid:
                raise ConfigError(
                    f"{where}grid: expected a table of field = [values], got {grid!r}"
                )
            for f, vs in grid.items():
                if not isinstance(vs, list) or not vs:
                    raise ConfigError(f"{where}{f}: empty grid (expected a non-empty list)")
            fields = tuple(grid)
            values = tuple(product(*grid.values()))
            kind, shape = "grid", tuple(len(v) for v in grid.values())
        elif "field" in ax:
            vs = ax.get("values")
            if not isinstance(vs, list) or not vs:
                raise ConfigError(f"{where}{ax['field']}: empty values (expected a non-empty list)")
            fields, values, kind, shape = (
                (ax["field"],),
                tuple((v,) for v in vs),
                "list",
                (len(vs),),
            )
        elif "fields" in ax:
            fields = tuple(ax["fields"])
            vs = ax.get("values")
            if not isinstance(vs, list) or not vs:
                raise ConfigError(f"{where}{', '.join(fields)}: empty values")
            for v in vs:
                if not isinstance(v, list) or len(v) != len(fields):
                    raise ConfigError(
                        f"{where}values: expected lists of {len(fields)} values "
                        f"({', '.join(fields)}), got {v!r}"
                    )
            values, kind, shape = tuple(tuple(v) for v in vs), "linked", (len(vs),)
        else:
            raise ConfigError(f"{where}expected 'field' + 'values', 'fields' + 'values' or 'grid'")
        ids = []
        for combo in values:
            st = setup
            for f, v in zip(fields, combo, strict=True):
                st = set_field(st, str(f), v, where)
            label = ", ".join(f"{f}={_fmt(v)}" for f, v in zip(fields, combo, strict=True))
            ids.append(point(st, label))
        axes.append(Axis(name, kind, fields, values, tuple(ids), shape))
    return SweepSpec(p, k, s, dict(doc.get("base", {})), tuple(points), tuple(axes))


def _read_toml(p: Path) -> dict[str, Any]:
    try:
        doc = tomllib.loads(p.read_text())
    except OSError as e:
        raise ConfigError(f"{p}: cannot read the spec ({e.strerror})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML ({e})") from None
    unknown = set(doc) - {"sweep", "base", "axis"}
    if unknown:
        raise ConfigError(f"{p}: unknown section(s) {sorted(unknown)}; expected sweep, base, axis")
    return doc


def _head(
    p: Path, doc: Mapping[str, Any], studies: int | None, seed: int | None
) -> tuple[int, int, Setup]:
    """K, the seed and the base setup of a spec (command-line values win)."""
    head = doc.get("sweep", {})
    bad = set(head) - {"studies", "seed", "name", "description"}
    if bad:
        raise ConfigError(f"{p}: [sweep] unknown key(s) {sorted(bad)}; expected studies, seed")
    k = _positive_int(studies if studies is not None else head.get("studies", 10), "--studies")
    s = seed if seed is not None else head.get("seed", 0)
    if isinstance(s, bool) or not isinstance(s, int) or not 0 <= s < 2**63:
        raise ConfigError(f"{p}: seed: expected an integer in [0, 2**63), got {s!r}")
    setup = Setup()
    for f, v in doc.get("base", {}).items():
        setup = set_field(setup, f, v, f"{p}: [base] ")
    return k, int(s), setup


def load_base(path: str | Path) -> Setup:
    """The ``[base]`` configuration of a spec (its axes, if any, are not used here).

    Raises:
        ConfigError: as :func:`load_spec`.
    """
    p = Path(path)
    return _head(p, _read_toml(p), 1, 0)[2]


# ------------------------------------------------------------------ running
def study_seed(seed: int, point: int, study: int) -> int:
    """Seed of study k of point p: 63 bits of ``SeedSequence(seed, spawn_key=(p, k))``."""
    ss = np.random.SeedSequence(int(seed), spawn_key=(int(point), int(study)))
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))


def _key(point: int, study: int) -> str:
    return f"p{point:04d}-s{study:04d}"


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with tmp.open("w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)  # a killed run leaves no half-written study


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
        resume: run only the studies not yet in ``out/studies``.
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
                k for k in set(stored) | set(manifest) if stored.get(k) != manifest.get(k)
            )
            if diff:
                raise ConfigError(f"{mpath}: cannot resume, it differs in {', '.join(diff)}")
        else:
            _write_atomic(mpath, json.dumps(manifest, indent=1))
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
                    _write_atomic(sdir / f"{summary.key}.json", json.dumps(rec))
                    bar.update(1)
        records = []
        for pt in points:
            for k in range(studies):
                stored_rec = _load_record(sdir / f"{_key(pt.index, k)}.json")
                if stored_rec is None:
                    raise StoreError(f"{sdir}: study {_key(pt.index, k)} is missing or damaged")
                records.append(stored_rec)
    return records


# ------------------------------------------------------------------ aggregation
def wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a proportion k / n (95 % by default); (nan, nan) for n = 0."""
    if n == 0:
        return math.nan, math.nan
    p = k / n
    d = 1.0 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (0.0 if k == 0 else max(0.0, c - h)), (1.0 if k == n else min(1.0, c + h))


def _t_ci(x: np.ndarray) -> tuple[float, float, float]:
    """Mean and 95 % t interval of the finite values (NaNs where undefined)."""
    from scipy import stats as ss

    x = x[np.isfinite(x)]
    if x.size == 0:
        return math.nan, math.nan, math.nan
    m = float(np.mean(x))
    if x.size < 2:
        return m, math.nan, math.nan
    h = float(ss.t.ppf(0.975, x.size - 1) * np.std(x, ddof=1) / math.sqrt(x.size))
    return m, m - h, m + h


def aggregate(
    records: Sequence[Mapping[str, Any]], findings: Sequence[str]
) -> list[dict[str, Any]]:
    """Per point and finding: studies, reproduced, not testable, fraction with Wilson CI,
    mean effect with its 95 % t CI."""
    by_point: dict[int, list[Mapping[str, Any]]] = {}
    for r in records:
        by_point.setdefault(int(r["point"]), []).append(r)
    out = []
    for point, recs in sorted(by_point.items()):
        for name in findings:
            verdicts = [r["verdicts"].get(name) for r in recs]
            k = sum(v == "reproduced" for v in verdicts)
            lo, hi = wilson(k, len(recs))
            effects = np.asarray([r["effects"].get(name, math.nan) for r in recs], np.float64)
            m, elo, ehi = _t_ci(effects)
            out.append(
                {
                    "point": point,
                    "finding": name,
                    "studies": len(recs),
                    "reproduced": k,
                    "not_testable": sum(v == "not testable" for v in verdicts),
                    "fraction": k / len(recs),
                    "fraction_lo": lo,
                    "fraction_hi": hi,
                    "effect": m,
                    "effect_lo": elo,
                    "effect_hi": ehi,
                }
            )
    return out


def study_table(
    records: Sequence[Mapping[str, Any]], columns: Mapping[int, Mapping[str, Any]]
) -> list[dict[str, Any]]:
    """One flat row per study: point, study, seed, the point's ``columns``, metrics,
    ``verdict.NAME`` and ``effect.NAME``."""
    rows = []
    for r in records:
        row: dict[str, Any] = {"point": r["point"], "study": r["study"], "seed": r["seed"]}
        row.update(columns.get(int(r["point"]), {}))
        row.update(r["metrics"])
        row.update({f"verdict.{k}": v for k, v in r["verdicts"].items()})
        row.update({f"effect.{k}": v for k, v in r["effects"].items()})
        row["wall_s"] = r["wall_s"]
        rows.append(row)
    return rows


def write_table(rows: Sequence[Mapping[str, Any]], stem: Path) -> Path:
    """``stem.parquet`` with pyarrow, else ``stem.csv``; the path written."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return write_csv(rows, stem.with_suffix(".csv"))
    path = stem.with_suffix(".parquet")
    tmp = path.with_name(f".{path.name}.tmp")
    pq.write_table(pa.Table.from_pylist([dict(r) for r in rows]), tmp)
    os.replace(tmp, path)
    return path


def write_csv(rows: Sequence[Mapping[str, Any]], path: Path) -> Path:
    import csv

    names = list(dict.fromkeys(k for r in rows for k in r))
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, names)
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)
    return path


# ------------------------------------------------------------------ HTML
def png(fig: Any) -> str:
    """A matplotlib figure as an ``<img>`` with a base64 PNG (the page stays one file)."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    data = base64.b64encode(buf.getvalue()).decode("ascii")
    return f'<img alt="plot" src="data:image/png;base64,{data}">'


_CSS = (
    "body{font-family:sans-serif;max-width:1100px;margin:1em auto;padding:0 1em}"
    "table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ccc;padding:2px 6px}"
    "th{background:#eee}td.n{text-align:right}img{max-width:100%}"
)


def page(title: str, body: str) -> str:
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>{body}</body></html>"
    )


def _num(x: float, fmt: str = ".2f") -> str:
    return "n/a" if x is None or not math.isfinite(x) else format(x, fmt)


def _axis_plot(
    axis: Axis, agg: Mapping[tuple[int, str], Mapping[str, Any]], names: Sequence[str]
) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if axis.kind == "grid" and len(axis.shape) == 2:
        cols = 3
        rows = math.ceil(len(names) / cols)
        fig, axs = plt.subplots(rows, cols, figsize=(4 * cols, 3.2 * rows), squeeze=False)
        ylab, xlab = ([_fmt(v) for v in dict.fromkeys(c[i] for c in axis.values)] for i in (0, 1))
        for ax, name in zip(axs.flat, names, strict=False):
            z = np.asarray([agg[p, name]["fraction"] for p in axis.points]).reshape(axis.shape)
            im = ax.imshow(z, vmin=0, vmax=1, cmap="viridis", origin="lower", aspect="auto")
            ax.set_xticks(range(axis.shape[1]), xlab)
            ax.set_yticks(range(axis.shape[0]), ylab)
            ax.set_xlabel(axis.fields[1], fontsize=8)
            ax.set_ylabel(axis.fields[0], fontsize=8)
            ax.set_title(name, fontsize=9)
        for ax in list(axs.flat)[len(names) :]:
            ax.axis("off")
        fig.colorbar(im, ax=axs, shrink=0.6, label="fraction reproducing")
        return png(fig)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4))
    x = np.arange(len(axis.points))
    labels = [", ".join(_fmt(v) for v in c) for c in axis.values]
    any_effect = False
    for c, name in enumerate(names):
        rs = [agg[p, name] for p in axis.points]
        f = np.asarray([r["fraction"] for r in rs])
        err = np.asarray(
            [[r["fraction"] - r["fraction_lo"], r["fraction_hi"] - r["fraction"]] for r in rs]
        ).T
        style = {"marker": "o", "capsize": 3, "label": name, "color": f"C{c % 10}"}
        a1.errorbar(x, f, yerr=np.clip(np.nan_to_num(err), 0, None), **style)
        e = np.asarray([r["effect"] for r in rs], np.float64)
        if np.isfinite(e).any():
            eerr = np.asarray(
                [[r["effect"] - r["effect_lo"], r["effect_hi"] - r["effect"]] for r in rs]
            ).T
            a2.errorbar(x, e, yerr=np.clip(np.nan_to_num(eerr), 0, None), **style)
            any_effect = True
    for ax, yl in (
        (a1, "fraction of studies reproducing (Wilson 95 % CI)"),
        (a2, "effect size (95 % CI)"),
    ):
        ax.set_xticks(x, labels, rotation=20, fontsize=8)
        ax.set_xlabel(" / ".join(axis.fields), fontsize=8)
        ax.set_ylabel(yl, fontsize=8)
        ax.grid(alpha=0.3)
    a1.set_ylim(-0.05, 1.05)
    a2.axhline(0, color="k", lw=0.5)
    a1.legend(fontsize=7, loc="best")
    if any_effect:
        a2.legend(fontsize=7, loc="best")
    return png(fig)


def sweep_html(
    spec: SweepSpec, agg_rows: Sequence[Mapping[str, Any]], names: Sequence[str], wall_s: float
) -> str:
    """The sweep's self-contained summary page."""
    agg = {(int(r["point"]), str(r["finding"])): r for r in agg_rows}
    doc = {f.name: f for f in FINDINGS}
    parts = [
        f"<p>Spec <code>{html.escape(str(spec.path))}</code>: {len(spec.points)} points, "
        f"{spec.studies} studies each, seed {spec.seed}, cosurg {__version__}; "
        f"{wall_s:.0f} s in this run. Each study draws new participants and runs the full "
        "protocol summary-only; its findings are decided as the report does. The IRL paths are "
        "learned once per point with the sweep seed, so the IRL and smoothing findings are the "
        "same in every study of a point. Fraction: studies reproducing the finding (Wilson "
        "95 % CI); effect: Cliff's delta in the paper's direction for comparisons of modes, "
        "(mean − 0.86)/0.35 for the prediction error, ε² for the Kruskal-Wallis finding "
        "(mean, 95 % t CI).</p>",
        "<h2>Findings</h2><ul>"
        + "".join(
            f"<li><b>{n}</b>: {html.escape(doc[n].finding)} (paper: "
            f"{html.escape(doc[n].paper)})</li>"
            for n in names
            if n in doc
        )  # fmt: skip
        + "</ul>",
    ]
    for axis in spec.axes:
        parts.append(
            f"<h2>Axis {html.escape(axis.name)}: {html.escape(', '.join(axis.fields))}</h2>"
        )
        parts.append(_axis_plot(axis, agg, names))
        head = "".join(f"<th>{html.escape(n)}</th>" for n in names)
        body = []
        for combo, p in zip(axis.values, axis.points, strict=True):
            cells = []
            for n in names:
                r = agg[p, n]
                cells.append(
                    f"<td class=n>{r['reproduced']}/{r['studies']} = {_num(r['fraction'])} "
                    f"[{_num(r['fraction_lo'])}, {_num(r['fraction_hi'])}]"
                    + (
                        f"<br>d {_num(r['effect'])} "
                        f"[{_num(r['effect_lo'])}, {_num(r['effect_hi'])}]"
                        if math.isfinite(r["effect"])
                        else ""
                    )  # fmt: skip
                    + "</td>"
                )
            label = html.escape(", ".join(_fmt(v) for v in combo))
            body.append(f"<tr><td>{label} (point {p})</td>{''.join(cells)}</tr>")
        parts.append(f"<table><tr><th>value</th>{head}</tr>{''.join(body)}</table>")
    return page("cosurg sweep: what it takes to reproduce the paper", "".join(parts))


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
    records = run_studies(
        o, "sweep", spec.points, spec.studies, spec.seed, executor=executor, workers=workers,
        address=address, resume=resume, progress=progress,
    )  # fmt: skip
    names = [f.name for f in FINDINGS]
    fields = list(dict.fromkeys(f for a in spec.axes for f in a.fields))
    columns = {
        pt.index: {f: _fmt(get_field(pt.setup, f)) for f in fields} | {"label": pt.label}
        for pt in spec.points
    }
    table = write_table(study_table(records, columns), o / "studies")
    agg_rows = aggregate(records, names)
    points = write_csv([columns[r["point"]] | r for r in agg_rows], o / "points.csv")
    page_path = o / "summary.html"
    _write_atomic(page_path, sweep_html(spec, agg_rows, names, time.perf_counter() - t0))
    return {"table": table, "points": points, "html": page_path}
