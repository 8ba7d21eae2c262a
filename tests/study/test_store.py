"""The study database: round trip, atomic commits, foreign and newer files, export."""

from __future__ import annotations

import csv
import sqlite3
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cosurg.errors import CosurgError, StoreError
from cosurg.study.export import export
from cosurg.study.store import BATCH_TICKS, SCHEMA_VERSION, StudyStore


def _design(n: int = 3) -> list[dict[str, Any]]:
    modes = ("none", "simple", "auto")
    return [
        {"id": i + 1, "participant": "P1", "task": 1, "mode": modes[i % 3], "path": 1 + i // 3,
         "order": i + 1, "seed": 1000 + i}
        for i in range(n)
    ]  # fmt: skip


def _create(path: Path, n: int = 3) -> StudyStore:
    ref = np.linspace(0.0, 1.0, 12).reshape(4, 3)
    return StudyStore.create(
        path,
        {"participants": 1, "seed": 7, "nested": {"a": [1, 2]}},
        7,
        [("P1", {"delay_s": 0.2, "name": "P1"})],
        _design(n),
        {1: {"cache_key": "k1", "reference_mm": ref, "planned_mm": ref[::-1], "raw_mm": ref[:2]}},
    )


def _record(n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {
        "t": np.arange(n) * 0.01,
        "measured": rng.standard_normal((n, 3)),
        "predicted": rng.standard_normal((n, 10, 3)),
        "rule": rng.integers(-1, 3, n).astype(np.int8),
        "ik_clamped": rng.random(n) < 0.5,
    }


def test_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    db = tmp_path / "study.db"
    rec = _record(2 * BATCH_TICKS + 17, rng)  # three batches
    with _create(db) as store:
        store.commit_trial(2, rec, {"success": True, "ldlj": -5.5, "completion_time_s": np.nan,
                                    "rule_switches": 4})  # fmt: skip
    with StudyStore.open(db) as store:
        assert store.study()["config"] == {"participants": 1, "seed": 7, "nested": {"a": [1, 2]}}
        assert store.study()["seed"] == 7
        assert store.participants() == [{"id": "P1", "idx": 0, "kind": "simulated",
                                         "params": {"delay_s": 0.2, "name": "P1"}}]  # fmt: skip
        paths = store.paths()
        np.testing.assert_array_equal(
            paths[1]["planned_mm"], np.linspace(0, 1, 12).reshape(4, 3)[::-1]
        )
        got = store.samples(2)
        assert set(got) == set(rec)
        for k, v in rec.items():
            assert got[k].dtype == v.dtype and got[k].shape == v.shape
            np.testing.assert_array_equal(got[k], v)  # exact: raw bytes
        assert store.n_sample_rows(2) == 3 * len(rec)
        rows = store.trials()
        assert [r["status"] for r in rows] == ["pending", "done", "pending"]
        done = rows[1]
        assert done["success"] == 1 and done["ldlj"] == -5.5 and done["rule_switches"] == 4
        assert done["completion_time_s"] is None  # NaN is stored as NULL
        assert [r["id"] for r in store.trials(status="pending")] == [1, 3]
        assert store.samples(1) == {}


def test_wal_mode(tmp_path: Path) -> None:
    with _create(tmp_path / "s.db") as store:
        assert store._conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert store._conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION


def test_commit_is_atomic(tmp_path: Path) -> None:
    db = tmp_path / "s.db"
    rng = np.random.default_rng(1)
    with _create(db) as store:
        # The outcome fails after the samples were inserted in the same transaction.
        with pytest.raises(ValueError):
            store.commit_trial(1, _record(50, rng), {"ldlj": "not a number"})
        assert store.n_sample_rows() == 0
        assert store.trials()[0]["status"] == "pending"
        store.commit_trial(1, _record(50, rng), {"ldlj": -3.0})
        with pytest.raises(StoreError, match="trial 1 is done"):
            store.commit_trial(1, _record(50, rng), {"ldlj": -3.0})
        with pytest.raises(StoreError, match="trial 9 is missing"):
            store.commit_trial(9, _record(50, rng), {})
        with pytest.raises(StoreError, match="unknown outcome"):
            store.commit_trial(2, _record(50, rng), {"bogus": 1.0})
        bad = _record(50, rng)
        bad["t"] = bad["t"][:-1]
        with pytest.raises(StoreError, match="differ in length"):
            store.commit_trial(2, bad, {})
        assert store.n_sample_rows() == len(bad)  # only trial 1's rows
    with StudyStore.open(db) as store:
        assert [r["status"] for r in store.trials()] == ["done", "pending", "pending"]


def test_uncommitted_transaction_is_lost_on_crash(tmp_path: Path) -> None:
    """A writer that dies inside its transaction leaves nothing (what kill -9 does)."""
    db = tmp_path / "s.db"
    _create(db).close()
    conn = sqlite3.connect(db, isolation_level=None)
    conn.execute("BEGIN IMMEDIATE")
    conn.execute("INSERT INTO samples VALUES (1, 't', 0, 0, '1', '<f8', x'0000000000000000')")
    conn.close()  # closed without COMMIT: as if the process had been killed
    with StudyStore.open(db) as store:
        assert store.n_sample_rows() == 0
        assert store.trials()[0]["status"] == "pending"


def test_refuses_to_overwrite(tmp_path: Path) -> None:
    db = tmp_path / "s.db"
    _create(db).close()
    with pytest.raises(StoreError, match="already exists"):
        _create(db)


def test_foreign_and_newer_databases(tmp_path: Path) -> None:
    other = tmp_path / "other.db"
    with sqlite3.connect(other) as c:
        c.execute("CREATE TABLE meta (key TEXT, value TEXT)")
        c.execute("INSERT INTO meta VALUES ('magic', 'something-else')")
    before = other.read_bytes()
    with pytest.raises(StoreError, match=r"other\.db: not a cosurg study"):
        StudyStore.open(other)
    assert other.read_bytes() == before  # not switched to WAL or otherwise touched
    assert not Path(f"{other}-wal").exists()
    empty = tmp_path / "empty.db"
    sqlite3.connect(empty).close()
    empty.write_bytes(b"")
    with pytest.raises(StoreError, match=r"empty\.db: not a cosurg study"):
        StudyStore.open(empty)
    text = tmp_path / "notes.db"
    text.write_text("hello, this is not SQLite\n" * 100)
    with pytest.raises(StoreError, match=r"notes\.db: not a cosurg study"):
        StudyStore.open(text)
    with pytest.raises(StoreError, match="no such study"):
        StudyStore.open(tmp_path / "missing.db")
    newer = tmp_path / "newer.db"
    _create(newer).close()
    with sqlite3.connect(newer) as c:
        c.execute(f"PRAGMA user_version={SCHEMA_VERSION + 1}")
    with pytest.raises(StoreError, match=rf"newer\.db: study schema version {SCHEMA_VERSION + 1}"):
        StudyStore.open(newer)


def _filled(tmp_path: Path) -> tuple[Path, dict[str, np.ndarray]]:
    db = tmp_path / "study.db"
    rec = _record(1100, np.random.default_rng(2))
    with _create(db) as store:
        store.commit_trial(3, rec, {"success": False, "path_error_mm_s": 1.25})
    return db, rec


def test_export_csv(tmp_path: Path) -> None:
    db, rec = _filled(tmp_path)
    files = export(db, "csv", tmp_path / "out")
    assert [f.name for f in files] == [
        "participants.csv",
        "trials.csv",
        "questionnaire.csv",
        "samples.csv",
    ]
    with (tmp_path / "out" / "trials.csv").open() as f:
        trials = list(csv.DictReader(f))
    assert [r["status"] for r in trials] == ["pending", "pending", "done"]
    assert float(trials[2]["path_error_mm_s"]) == 1.25 and trials[2]["ldlj"] == ""
    with (tmp_path / "out" / "samples.csv").open() as f:
        header = f.readline().strip().split(",")
    assert header[:2] == ["trial_id", "tick"]
    assert "measured_x" in header and "predicted_10_z" in header and "rule" in header
    data = np.loadtxt(tmp_path / "out" / "samples.csv", delimiter=",", skiprows=1)
    assert data.shape == (1100, len(header))
    np.testing.assert_array_equal(data[:, 0], 3)
    np.testing.assert_array_equal(data[:, header.index("measured_y")], rec["measured"][:, 1])
    np.testing.assert_array_equal(data[:, header.index("predicted_3_x")], rec["predicted"][:, 2, 0])
    np.testing.assert_array_equal(data[:, header.index("rule")], rec["rule"])


def test_export_parquet(tmp_path: Path) -> None:
    pq = pytest.importorskip("pyarrow.parquet")
    db, rec = _filled(tmp_path)
    export(db, "parquet", tmp_path)
    samples = pq.read_table(tmp_path / "samples.parquet").to_pydict()
    np.testing.assert_array_equal(samples["measured_z"], rec["measured"][:, 2])
    np.testing.assert_array_equal(samples["ik_clamped"], rec["ik_clamped"])
    trials = pq.read_table(tmp_path / "trials.parquet").to_pydict()
    assert trials["status"] == ["pending", "pending", "done"]


def test_export_errors(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    db, _ = _filled(tmp_path)
    with pytest.raises(CosurgError, match="format"):
        export(db, "xlsx")
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # import pyarrow -> ImportError
    with pytest.raises(CosurgError, match="pyarrow"):
        export(db, "parquet", tmp_path)
    with pytest.raises(StoreError, match="no such study"):
        export(tmp_path / "nope.db")


def test_questionnaire_answers_round_trip_and_are_checked(tmp_path: Path) -> None:
    from cosurg.errors import DataError
    from cosurg.study.protocol import LikertAnswer

    db = tmp_path / "study.db"
    answers = [LikertAnswer("P1", "auto", 4, "performance", 5),
               LikertAnswer("P1", "none", 4, "efficiency", 2)]  # fmt: skip
    with _create(db) as store:
        assert store.answers() == []  # simulated participants give none
        store.add_answers(answers)
        with pytest.raises(StoreError, match="questionnaire"):
            store.add_answers([LikertAnswer("P9", "auto", 1, "efficiency", 3)])  # no such person
        with pytest.raises(StoreError, match="questionnaire"):
            store.add_answers(answers[:1])  # already stored
    with StudyStore.open(db) as store:
        assert store.answers() == sorted(answers, key=lambda a: (a.mode, a.statement))
    with pytest.raises(DataError, match="score"):
        LikertAnswer("P1", "auto", 4, "performance", 6)
    out = export(db, "csv", tmp_path / "csv")
    rows = list(csv.DictReader((tmp_path / "csv" / "questionnaire.csv").open()))
    assert [r["score"] for r in rows] == ["5", "2"] and len(out) == 4  # auto before none


def test_older_schema_is_refused_in_one_line(tmp_path: Path) -> None:
    """A schema-1 database (before the path/after_trials renames) gives a clear error."""
    old = tmp_path / "old.db"
    _create(old).close()
    with sqlite3.connect(old) as c:
        c.execute("PRAGMA user_version=1")
    with pytest.raises(StoreError) as err:
        StudyStore.open(old)
    msg = str(err.value)
    assert "\n" not in msg and "schema version 1" in msg and "older cosurg" in msg
    assert f"reads version {SCHEMA_VERSION}" in msg and SCHEMA_VERSION == 3


def test_live_session_columns(tmp_path: Path) -> None:
    """participants.kind, the 'aborted' status, live_stats and the optional held field."""
    db = tmp_path / "live.db"
    ref = np.linspace(0.0, 1.0, 12).reshape(4, 3)
    paths = {1: {"cache_key": "k", "reference_mm": ref, "planned_mm": ref, "raw_mm": ref}}
    people = [("P1", {"name": "P1"}), ("H1", {"name": "H1"}, "live")]
    design = [dict(r, participant=p) for r, p in zip(_design(2), ("P1", "H1"), strict=True)]
    with pytest.raises(StoreError, match="kind 'robot'"):
        StudyStore.create(tmp_path / "x.db", {}, 1, [("H1", {}, "robot")], [], paths)
    rng = np.random.default_rng(0)
    stats = {"period_error_s": {"p50": 1e-5, "p99": 2e-4, "max": 1e-3}, "missed": 3}
    with StudyStore.create(db, {}, 1, people, design, paths) as store:
        assert [p["kind"] for p in store.participants()] == ["simulated", "live"]
        rec = dict(_record(30, rng), held=np.arange(30) % 7 == 0)
        with pytest.raises(StoreError, match="held"):
            store.commit_trial(2, dict(rec, held=rec["held"].astype(np.int8)), {})
        with pytest.raises(StoreError, match="live_stats"):
            store.commit_trial(2, rec, {}, live_stats={"p99": float("nan")})
        with pytest.raises(StoreError, match="status"):
            store.commit_trial(2, rec, {}, status="paused")
        assert store.trials()[1]["status"] == "pending" and store.n_sample_rows() == 0
        store.commit_trial(2, rec, {"n_ticks": 30}, live_stats=stats, status="aborted")
        store.commit_trial(1, _record(30, rng), {"n_ticks": 30})
    with StudyStore.open(db) as store:
        assert [r["status"] for r in store.trials()] == ["done", "aborted"]
        assert store.live_stats(2) == stats and store.live_stats(1) is None
        np.testing.assert_array_equal(store.samples(2)["held"], rec["held"])
        assert store.samples(2)["held"].dtype == np.bool_
        assert [r["id"] for r in store.trials(status="done")] == [1]
        with pytest.raises(StoreError, match="trial 2 is aborted"):
            store.commit_trial(2, rec, {})
    with sqlite3.connect(db) as c, pytest.raises(sqlite3.IntegrityError):
        c.execute("UPDATE participants SET kind = 'robot' WHERE id = 'P1'")
