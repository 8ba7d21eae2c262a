"""One SQLite database per study: crash-safe recording (issue #5 §3).

Standard library ``sqlite3`` in WAL mode with ``synchronous=FULL``: a committed trial
survives ``kill -9`` (and a power cut). The schema version is ``PRAGMA user_version``
and the ``meta`` table holds ``magic = 'cosurg-study'``; a file without them is not a
study, and a file of another version is refused with a one-line error (schema 1, of
cosurg before the redesign step of issue 8, named the path index ``trial``; it is
not migrated: its numbers came from another configuration layout).

Tables:

- ``meta(key, value)``: magic, schema version, package version that created it.
- ``study``: one row: resolved config (JSON), seed, package version, created and
  finished times (UTC ISO 8601), wall time of the last run [s].
- ``participants(id, idx, params, kind)``: parameters as JSON; ``kind`` is
  ``'simulated'`` (the default) or ``'live'`` (a person at a real input device).
- ``paths(path, reference_mm, planned_mm, raw_mm, cache_key)``: the reference and the
  LfD planned path of every bundled path, as array BLOBs (see below), so that a resumed
  study drives its trials with exactly the paths it started with.
- ``trials``: the whole design is inserted up front with ``status = 'pending'``; a
  trial becomes ``'done'`` with its outcome and metrics in the transaction that also
  writes its samples, or ``'aborted'`` (a live trial stopped before its end: its
  samples so far are kept, its metrics stay NULL unless given). ``path`` is the
  bundled path index 1..4 (the paper's "trial 1..4"). ``live_stats`` is NULL for
  simulated trials; for live ones a JSON object of the real-time loop's figures
  (loop period p50/p99/max error [s], missed deadlines, device counters), written by
  :meth:`StudyStore.commit_trial` with the trial.
- ``questionnaire(participant, mode, after_trials, statement, score)``: the answers of real
  participants to the paper's two 5-point Likert statements
  (:class:`~cosurg.study.protocol.LikertAnswer`); empty for simulated participants.
- ``samples(trial_id, field, batch, tick0, shape, dtype, data)``: the per-tick record,
  one row per field and batch of :data:`BATCH_TICKS` ticks. Fields are free (the
  runner stores every field of a ``TrialRecord``); ``held``, when given, must be a
  (T,) bool array (the ticks where the tool held, e.g. a silent device).

Why per-batch BLOBs rather than one row per tick: a default study records about
120 x 1000 ticks x 60 numbers; as rows that is ~10^5 inserts of 60 columns (slow, and a
predicted (T, m, 3) array does not fit columns without a fixed m), as BLOBs it is a few
thousand inserts of raw little-endian bytes that round-trip exactly (no float32 loss,
so the determinism test can compare arrays bit for bit) and reload with one
``np.frombuffer``. Each row names its shape and dtype, so the format is
self-describing and :func:`cosurg.study.export.export` needs no knowledge of the record's fields.

A trial is committed in one transaction (samples + trial row); a process killed before
the ``COMMIT`` leaves neither. The runner keeps the design rows pending until then.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import sqlite3
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cosurg import __version__
from cosurg.errors import StoreError
from cosurg.study.protocol import LikertAnswer

__all__ = [
    "BATCH_TICKS",
    "DESIGN_COLUMNS",
    "MAGIC",
    "METRIC_COLUMNS",
    "PARTICIPANT_KINDS",
    "SCHEMA_VERSION",
    "TRIAL_STATUSES",
    "StudyStore",
    "array_from_blob",
    "array_to_blob",
]

MAGIC = "cosurg-study"
SCHEMA_VERSION = 3
BATCH_TICKS = 1024

# Outcome and metric columns of a finished trial (REAL unless listed in _INT_COLUMNS).
METRIC_COLUMNS: tuple[str, ...] = (
    "success",
    "completion_time_s",
    "path_error_mm_s",
    "path_error_mm2",
    "ldlj",
    "sparc",
    "prediction_error_mm",
    "prediction_error_hand_mm",
    "alpha_mean",
    "alpha_share_above_half",
    "rule_switches",
    "duration_s",
    "n_ticks",
    "disturbance_x_mm",
    "disturbance_y_mm",
    "disturbance_z_mm",
)
_INT_COLUMNS = frozenset({"success", "rule_switches", "n_ticks"})
DESIGN_COLUMNS: tuple[str, ...] = ("id", "participant", "task", "mode", "path", "order", "seed")
TRIAL_STATUSES: tuple[str, ...] = ("pending", "done", "aborted")
PARTICIPANT_KINDS: tuple[str, ...] = ("simulated", "live")

_SCHEMA = f"""
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE study (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    config TEXT NOT NULL,
    seed INTEGER NOT NULL,
    package_version TEXT NOT NULL,
    created_utc TEXT NOT NULL,
    finished_utc TEXT,
    wall_s REAL
);
CREATE TABLE participants (
    id TEXT PRIMARY KEY,
    idx INTEGER NOT NULL,
    params TEXT NOT NULL,
    kind TEXT NOT NULL DEFAULT 'simulated' CHECK (kind IN ('simulated', 'live'))
);
CREATE TABLE paths (
    path INTEGER PRIMARY KEY,
    cache_key TEXT NOT NULL,
    reference_mm BLOB NOT NULL,
    planned_mm BLOB NOT NULL,
    raw_mm BLOB NOT NULL
);
CREATE TABLE trials (
    id INTEGER PRIMARY KEY,
    participant TEXT NOT NULL REFERENCES participants(id),
    task INTEGER NOT NULL,
    mode TEXT NOT NULL,
    path INTEGER NOT NULL,
    "order" INTEGER NOT NULL,
    seed INTEGER NOT NULL,
    status TEXT NOT NULL DEFAULT 'pending' CHECK (status IN ('pending', 'done', 'aborted')),
    {", ".join(f"{c} {'INTEGER' if c in _INT_COLUMNS else 'REAL'}" for c in METRIC_COLUMNS)},
    live_stats TEXT,
    UNIQUE (participant, task, mode, path)
);
CREATE TABLE questionnaire (
    participant TEXT NOT NULL REFERENCES participants(id),
    mode TEXT NOT NULL CHECK (mode IN ('none', 'simple', 'auto')),
    after_trials INTEGER NOT NULL CHECK (after_trials >= 1),
    statement TEXT NOT NULL CHECK (statement IN ('efficiency', 'performance')),
    score INTEGER NOT NULL CHECK (score BETWEEN 1 AND 5),
    PRIMARY KEY (participant, mode, after_trials, statement)
);
CREATE TABLE samples (
    trial_id INTEGER NOT NULL REFERENCES trials(id),
    field TEXT NOT NULL,
    batch INTEGER NOT NULL,
    tick0 INTEGER NOT NULL,
    shape TEXT NOT NULL,
    dtype TEXT NOT NULL,
    data BLOB NOT NULL,
    PRIMARY KEY (trial_id, field, batch)
);
"""


def _utc_now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def array_to_blob(a: NDArray[Any]) -> tuple[str, str, bytes]:
    """(shape, dtype, bytes) of an array in little-endian C order."""
    arr = np.ascontiguousarray(a)
    arr = arr.astype(arr.dtype.newbyteorder("<"), copy=False)
    return ",".join(str(n) for n in arr.shape), arr.dtype.str, arr.tobytes()


def array_from_blob(shape: str, dtype: str, data: bytes) -> NDArray[Any]:
    """Inverse of :func:`array_to_blob` (a writable copy)."""
    dims = tuple(int(n) for n in shape.split(",")) if shape else ()
    return np.frombuffer(data, dtype=np.dtype(dtype)).reshape(dims).copy()


def _path_blob(a: NDArray[Any]) -> bytes:
    return np.ascontiguousarray(a, dtype="<f8").tobytes()


def _sql_value(name: str, v: Any) -> Any:
    if v is None:
        return None
    if name in _INT_COLUMNS:
        return int(v)
    f = float(v)
    return None if math.isnan(f) else f


class StudyStore:
    """An open study database. Create with :meth:`create`, reopen with :meth:`open`."""

    def __init__(self, path: Path, conn: sqlite3.Connection) -> None:
        self.path = path
        self._conn = conn

    # ------------------------------------------------------------------ opening
    @staticmethod
    def _configure(conn: sqlite3.Connection) -> None:
        conn.execute("PRAGMA journal_mode=WAL")
        conn.execute("PRAGMA synchronous=FULL")
        conn.execute("PRAGMA foreign_keys=ON")

    @classmethod
    def create(
        cls,
        path: str | Path,
        config: Mapping[str, Any],
        seed: int,
        participants: Sequence[tuple[str, Mapping[str, Any]] | tuple[str, Mapping[str, Any], str]],
        design: Sequence[Mapping[str, Any]],
        paths: Mapping[int, Mapping[str, Any]],
    ) -> StudyStore:
        """Create a new study database with its whole design, in one transaction.

        Args:
            path: database file; must not exist.
            config: resolved study configuration (JSON-ready).
            seed: study seed.
            participants: (id, params) or (id, params, kind) in order; ``kind`` is
                ``'simulated'`` (default) or ``'live'``.
            design: trial rows with the keys of ``DESIGN_COLUMNS``.
            paths: path index -> {"cache_key", "reference_mm", "planned_mm", "raw_mm"}.

        Raises:
            StoreError: the file exists, or a participant kind is unknown.
        """
        p = Path(path)
        people = [
            (str(t[0]), dict(t[1]), str(t[2]) if len(t) > 2 else "simulated") for t in participants
        ]
        for pid, _, kind in people:
            if kind not in PARTICIPANT_KINDS:
                raise StoreError(
                    f"participant {pid}: kind {kind!r}; expected one of {PARTICIPANT_KINDS}"
                )
        if p.exists():
            raise StoreError(f"{p}: already exists; refusing to overwrite a study database")
        conn = sqlite3.connect(p, isolation_level=None)  # explicit transactions only
        conn.row_factory = sqlite3.Row
        cls._configure(conn)
        store = cls(p, conn)
        with store._transaction():
            for stmt in _SCHEMA.split(";"):
                if stmt.strip():
                    conn.execute(stmt)
            conn.executemany(
                "INSERT INTO meta VALUES (?, ?)",
                [("magic", MAGIC), ("schema", str(SCHEMA_VERSION)), ("created_by", __version__)],
            )
            conn.execute(
                "INSERT INTO study (id, config, seed, package_version, created_utc) "
                "VALUES (1, ?, ?, ?, ?)",
                (json.dumps(config, sort_keys=True), int(seed), __version__, _utc_now()),
            )
            conn.executemany(
                "INSERT INTO participants (id, idx, params, kind) VALUES (?, ?, ?, ?)",
                [
                    (pid, i, json.dumps(par, sort_keys=True), kind)
                    for i, (pid, par, kind) in enumerate(people)
                ],
            )
            conn.executemany(
                "INSERT INTO paths VALUES (?, ?, ?, ?, ?)",
                [
                    (int(k), str(v["cache_key"]), _path_blob(v["reference_mm"]),
                     _path_blob(v["planned_mm"]), _path_blob(v["raw_mm"]))
                    for k, v in paths.items()
                ],
            )  # fmt: skip
            cols = ", ".join(f'"{c}"' for c in DESIGN_COLUMNS)
            conn.executemany(
                f"INSERT INTO trials ({cols}) VALUES ({', '.join('?' * len(DESIGN_COLUMNS))})",
                [tuple(row[c] for c in DESIGN_COLUMNS) for row in design],
            )
            conn.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
        return store

    @classmethod
    def open(cls, path: str | Path) -> StudyStore:
        """Open an existing study database and check it is one this version can read.

        Raises:
            StoreError: missing file, not a SQLite file, not a cosurg study, or another
                schema than :data:`SCHEMA_VERSION` (older or newer).
        """
        p = Path(path)
        if not p.is_file():
            raise StoreError(f"{p}: no such study database")
        conn = sqlite3.connect(p, isolation_level=None)
        conn.row_factory = sqlite3.Row
        try:  # read-only checks first: a foreign file is left as it was
            version = int(conn.execute("PRAGMA user_version").fetchone()[0])
            row = conn.execute("SELECT value FROM meta WHERE key = 'magic'").fetchone()
        except sqlite3.DatabaseError as e:
            conn.close()
            raise StoreError(f"{p}: not a cosurg study database ({e})") from None
        if row is None or row[0] != MAGIC:
            conn.close()
            raise StoreError(f"{p}: not a cosurg study database (no meta.magic = {MAGIC!r})")
        if version > SCHEMA_VERSION:
            conn.close()
            raise StoreError(
                f"{p}: study schema version {version} is newer than this cosurg "
                f"({__version__}) supports ({SCHEMA_VERSION}); upgrade cosurg to read it"
            )
        if version < 1:
            conn.close()
            raise StoreError(f"{p}: study database has no schema version (incomplete creation)")
        if version < SCHEMA_VERSION:
            conn.close()
            raise StoreError(
                f"{p}: study schema version {version} was written by an older cosurg; this "
                f"cosurg ({__version__}) reads version {SCHEMA_VERSION} only: run the study "
                "again into a new --out (export the old one with the cosurg that wrote it)"
            )
        cls._configure(conn)
        return cls(p, conn)

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> StudyStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        self._conn.execute("BEGIN IMMEDIATE")
        try:
            yield self._conn
        except BaseException:
            self._conn.execute("ROLLBACK")
            raise
        self._conn.execute("COMMIT")

    # ------------------------------------------------------------------ reading
    def study(self) -> dict[str, Any]:
        """The study row, with ``config`` parsed from JSON."""
        row = dict(self._conn.execute("SELECT * FROM study WHERE id = 1").fetchone())
        row["config"] = json.loads(row["config"])
        return row

    def participants(self) -> list[dict[str, Any]]:
        """Participants in order: {"id", "idx", "params", "kind"}."""
        rows = self._conn.execute("SELECT * FROM participants ORDER BY idx").fetchall()
        return [
            {"id": r["id"], "idx": r["idx"], "params": json.loads(r["params"]), "kind": r["kind"]}
            for r in rows
        ]

    def paths(self) -> dict[int, dict[str, Any]]:
        """Path index -> {"cache_key", "reference_mm", "planned_mm", "raw_mm"}; arrays (N, 3)."""
        out = {}
        for r in self._conn.execute("SELECT * FROM paths ORDER BY path"):
            out[int(r["path"])] = {
                "cache_key": r["cache_key"],
                **{
                    k: np.frombuffer(r[k], dtype="<f8").reshape(-1, 3).copy()
                    for k in ("reference_mm", "planned_mm", "raw_mm")
                },
            }
        return out

    def trials(self, status: str | None = None) -> list[dict[str, Any]]:
        """Trial rows in id order (all, or those with the given status).

        ``live_stats`` is the stored JSON text (or None); :meth:`live_stats` parses it.
        """
        if status is None:
            cur = self._conn.execute("SELECT * FROM trials ORDER BY id")
        else:
            cur = self._conn.execute("SELECT * FROM trials WHERE status = ? ORDER BY id", (status,))
        return [dict(r) for r in cur]

    def samples(self, trial_id: int) -> dict[str, NDArray[Any]]:
        """The per-tick record of one trial: field -> array, batches concatenated."""
        parts: dict[str, list[NDArray[Any]]] = {}
        cur = self._conn.execute(
            "SELECT field, shape, dtype, data FROM samples WHERE trial_id = ? "
            "ORDER BY field, batch",
            (int(trial_id),),
        )
        for r in cur:
            parts.setdefault(r["field"], []).append(
                array_from_blob(r["shape"], r["dtype"], r["data"])
            )
        return {k: np.concatenate(v, axis=0) for k, v in parts.items()}

    def live_stats(self, trial_id: int) -> dict[str, Any] | None:
        """The ``live_stats`` object of one trial, or None (simulated trials)."""
        row = self._conn.execute(
            "SELECT live_stats FROM trials WHERE id = ?", (int(trial_id),)
        ).fetchone()
        if row is None:
            raise StoreError(f"{self.path}: no trial {trial_id}")
        return None if row[0] is None else dict(json.loads(row[0]))

    def n_sample_rows(self, trial_id: int | None = None) -> int:
        if trial_id is None:
            return int(self._conn.execute("SELECT COUNT(*) FROM samples").fetchone()[0])
        q = "SELECT COUNT(*) FROM samples WHERE trial_id = ?"
        return int(self._conn.execute(q, (int(trial_id),)).fetchone()[0])

    # ------------------------------------------------------------------ writing
    def commit_trial(
        self,
        trial_id: int,
        samples: Mapping[str, NDArray[Any]],
        outcome: Mapping[str, Any],
        live_stats: Mapping[str, Any] | None = None,
        *,
        status: str = "done",
    ) -> None:
        """Write a finished trial atomically: its samples and its outcome, one transaction.

        Args:
            trial_id: a pending trial.
            samples: field -> array whose first axis is the tick (all the same length);
                ``held``, if given, is (T,) bool.
            outcome: values for the columns in :data:`METRIC_COLUMNS` (missing ones stay
                NULL; NaN is stored as NULL).
            live_stats: for a live trial, a JSON-ready mapping of the real-time loop's
                figures (loop period p50/p99/max error, missed deadlines, device
                counters); None for simulated trials.
            status: ``'done'``, or ``'aborted'`` for a live trial stopped early.

        Raises:
            StoreError: the trial does not exist or is not pending, the sample arrays
                disagree in length, ``held`` is not (T,) bool, an outcome key or the
                status is unknown, or ``live_stats`` is not JSON (finite numbers).
                Nothing is written.
        """
        if status not in ("done", "aborted"):
            raise StoreError(f"{self.path}: trial status {status!r}; expected 'done' or 'aborted'")
        unknown = set(outcome) - set(METRIC_COLUMNS)
        if unknown:
            raise StoreError(f"{self.path}: unknown outcome columns {sorted(unknown)}")
        lengths = {k: int(np.shape(v)[0]) for k, v in samples.items()}
        if len(set(lengths.values())) > 1:
            raise StoreError(f"{self.path}: sample fields differ in length: {lengths}")
        if "held" in samples:
            held = np.asarray(samples["held"])
            if held.ndim != 1 or held.dtype != np.bool_:
                raise StoreError(
                    f"{self.path}: sample field 'held': expected (T,) bool, "
                    f"got {held.dtype} {held.shape}"
                )
        stats_json = None
        if live_stats is not None:
            try:
                stats_json = json.dumps(dict(live_stats), sort_keys=True, allow_nan=False)
            except (TypeError, ValueError) as exc:
                raise StoreError(
                    f"{self.path}: trial {trial_id} live_stats: expected a JSON object of "
                    f"finite numbers, strings and lists ({exc})"
                ) from None
        with self._transaction() as conn:
            row = conn.execute("SELECT status FROM trials WHERE id = ?", (trial_id,)).fetchone()
            if row is None or row[0] != "pending":
                state = "missing" if row is None else row[0]
                raise StoreError(f"{self.path}: trial {trial_id} is {state}, expected pending")
            rows = []
            for name, arr in samples.items():
                a = np.asarray(arr)
                for b, lo in enumerate(range(0, max(a.shape[0], 1), BATCH_TICKS)):
                    shape, dtype, data = array_to_blob(a[lo : lo + BATCH_TICKS])
                    rows.append((trial_id, name, b, lo, shape, dtype, data))
            conn.executemany("INSERT INTO samples VALUES (?, ?, ?, ?, ?, ?, ?)", rows)
            names = list(outcome)
            sets = ", ".join([f"{c} = ?" for c in names] + ["status = ?", "live_stats = ?"])
            conn.execute(
                f"UPDATE trials SET {sets} WHERE id = ?",
                [_sql_value(c, outcome[c]) for c in names] + [status, stats_json, trial_id],
            )

    def add_participant(
        self,
        pid: str,
        params: Mapping[str, Any],
        kind: str,
        idx: int,
        design: Sequence[Mapping[str, Any]],
    ) -> None:
        """Add one participant and their trial rows to an existing study, in one transaction.

        A live study grows a participant at a time (``cosurg live`` with the same
        ``--out``); the paths and the configuration stay the study's.

        Raises:
            StoreError: the participant or one of the trial ids is already stored, or
                the kind is unknown.
        """
        if kind not in PARTICIPANT_KINDS:
            raise StoreError(
                f"participant {pid}: kind {kind!r}; expected one of {PARTICIPANT_KINDS}"
            )
        cols = ", ".join(f'"{c}"' for c in DESIGN_COLUMNS)
        try:
            with self._transaction() as conn:
                conn.execute(
                    "INSERT INTO participants (id, idx, params, kind) VALUES (?, ?, ?, ?)",
                    (pid, int(idx), json.dumps(dict(params), sort_keys=True), kind),
                )
                conn.executemany(
                    f"INSERT INTO trials ({cols}) VALUES ({', '.join('?' * len(DESIGN_COLUMNS))})",
                    [tuple(row[c] for c in DESIGN_COLUMNS) for row in design],
                )
        except sqlite3.IntegrityError as err:
            raise StoreError(
                f"{self.path}: cannot add participant {pid}: already stored, or a trial id "
                f"or (participant, task, mode, path) collides ({err})"
            ) from None

    def add_answers(self, answers: Iterable[LikertAnswer]) -> None:
        """Store questionnaire answers of real participants, in one transaction.

        Raises:
            StoreError: an answer names a participant the study does not have, or
                repeats one already stored.
        """
        rows = [
            (a.participant, a.mode, int(a.after_trials), a.statement, int(a.score)) for a in answers
        ]
        try:
            with self._transaction() as conn:
                conn.executemany("INSERT INTO questionnaire VALUES (?, ?, ?, ?, ?)", rows)
        except sqlite3.IntegrityError as exc:
            raise StoreError(
                f"{self.path}: questionnaire answers rejected ({exc}); each answer needs a "
                "participant of this study and a new (participant, mode, after_trials, statement)"
            ) from None

    def answers(self) -> list[LikertAnswer]:
        """The stored answers, ordered by participant, mode, after_trials, statement."""
        cur = self._conn.execute(
            "SELECT * FROM questionnaire ORDER BY participant, mode, after_trials, statement"
        )
        return [LikertAnswer(**dict(r)) for r in cur]

    def finish(self, wall_s: float) -> None:
        """Record the end time and the wall time of the run that finished the study."""
        with self._transaction() as conn:
            conn.execute(
                "UPDATE study SET finished_utc = ?, wall_s = ? WHERE id = 1",
                (_utc_now(), float(wall_s)),
            )
