"""The study runner: determinism, resume after kill -9, refusal to overwrite, LMS replay.

And the study process's life: spawn workers die with the parent (``kill -9`` and
SIGTERM, in a real subprocess; worker pids read from ``/proc``), SIGTERM is handled
like Ctrl-C, and one process at a time holds a study folder.
"""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cosurg.errors import ConfigError, StoreError
from cosurg.lfd import IRLConfig
from cosurg.study.lock import FolderLock
from cosurg.study.outcome import trial_outcome
from cosurg.study.protocol import StudyConfig
from cosurg.study.runner import SAMPLE_FIELDS, run_study
from cosurg.study.store import StudyStore
from cosurg.task.config import TaskConfig

# A small study: cheap IRL (10 updates: enough for the "learning failed" check of issue 10
# on paths 1 and 2), short trials, the disturbance early enough to happen.
SMALL = (
    "StudyConfig(participants={n}, seed=5, paths=(1, 2), irl=IRLConfig(iterations=10), "
    "curve_episodes_deep=20, curve_episodes_linear=20, "
    "task_config=TaskConfig(time_limit_s={limit}, disturbance_t_s=0.5))"
)
_NS = {"StudyConfig": StudyConfig, "IRLConfig": IRLConfig, "TaskConfig": TaskConfig}


def small(n: int = 1, limit: float = 2.0) -> StudyConfig:
    return eval(SMALL.format(n=n, limit=limit), dict(_NS))


def _dump(db: Path) -> tuple[list[tuple[Any, ...]], list[tuple[Any, ...]]]:
    """Trial rows and sample rows (arrays as raw bytes), for exact comparison."""
    with sqlite3.connect(db) as c:
        trials = c.execute("SELECT * FROM trials ORDER BY id").fetchall()
        samples = c.execute(
            "SELECT trial_id, field, batch, tick0, shape, dtype, data FROM samples "
            "ORDER BY trial_id, field, batch"
        ).fetchall()
    return trials, samples


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small study run uninterrupted with two worker processes."""
    out = tmp_path_factory.mktemp("reference")
    res = run_study(small(2, 3.0), out, progress=False, workers=2, report=False)
    assert res.n_trials == res.n_run == 2 * 2 * 3 * 2
    return res.db_path


@pytest.mark.slow
def test_determinism_one_seed_twice(reference_run: Path, tmp_path: Path) -> None:
    """Same seed, in-process (1 worker) vs 2 workers: identical databases."""
    res = run_study(small(2, 3.0), tmp_path, progress=False, workers=1, report=False)
    a, b = _dump(reference_run), _dump(res.db_path)
    assert len(a[0]) == 24 and len(a[1]) > 24
    assert a == b
    with StudyStore.open(res.db_path) as s, StudyStore.open(reference_run) as r:
        assert s.paths().keys() == r.paths().keys()
        for k, v in s.paths().items():
            np.testing.assert_array_equal(v["planned_mm"], r.paths()[k]["planned_mm"])
        rows = s.trials()
        assert all(row["status"] == "done" for row in rows)
        # Task 2 trials have their 10 mm disturbance, task 1 trials none.
        for row in rows:
            d = np.hypot.reduce([row[f"disturbance_{c}_mm"] for c in "xyz"])
            assert d == pytest.approx(10.0 if row["task"] == 2 else 0.0, abs=1e-12)


@pytest.mark.slow
def test_kill_9_then_resume_equals_uninterrupted(reference_run: Path, tmp_path: Path) -> None:
    code = (
        "from cosurg.study.protocol import StudyConfig\n"
        "from cosurg.lfd import IRLConfig\n"
        "from cosurg.task.config import TaskConfig\n"
        "from cosurg.study.runner import run_study\n"
        f"run_study({SMALL.format(n=2, limit=3.0)}, {str(tmp_path)!r}, progress=False, "
        "workers=1, report=False)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE)
    db = tmp_path / "study.db"
    done = 0
    deadline = time.monotonic() + 120.0
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if db.exists():
                try:
                    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as c:
                        done = c.execute(
                            "SELECT COUNT(*) FROM trials WHERE status = 'done'"
                        ).fetchone()[0]
                except sqlite3.OperationalError:
                    done = 0  # schema not committed yet
                if done >= 1:
                    break
            time.sleep(0.005)
        assert proc.poll() is None, f"study finished before the kill: {proc.stderr.read()!r}"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
        proc.stderr.close()  # type: ignore[union-attr]
    assert proc.returncode == -signal.SIGKILL
    with StudyStore.open(db) as store:
        rows = store.trials()
        finished = [r for r in rows if r["status"] == "done"]
        assert 1 <= len(finished) < len(rows)
        for r in rows:  # committed trials complete, the others without samples
            expected = len(SAMPLE_FIELDS) if r["status"] == "done" else 0
            assert store.n_sample_rows(r["id"]) == expected
        before = {r["id"]: (r, store.samples(r["id"])) for r in finished}
    with pytest.raises(StoreError, match="--resume"):
        run_study(small(2, 3.0), tmp_path, progress=False, workers=1)
    res = run_study(small(2, 3.0), tmp_path, resume=True, progress=False, workers=1, report=False)
    assert res.n_run == len(rows) - len(finished)
    with StudyStore.open(db) as store:
        for tid, (row, rec) in before.items():
            assert store.trials()[tid - 1] == row
            after = store.samples(tid)
            for k, v in rec.items():
                np.testing.assert_array_equal(after[k], v)
    assert _dump(db) == _dump(reference_run)


def test_resume_checks_the_config(tmp_path: Path) -> None:
    cfg = replace(small(1, 0.5), paths=(1,), tasks=(1,))
    res = run_study(cfg, tmp_path, progress=False, workers=1)
    assert res.n_run == 3
    again = run_study(cfg, tmp_path, resume=True, progress=False, workers=1, report=False)
    assert again.n_run == 0 and again.n_trials == 3
    with pytest.raises(ConfigError, match=r"seed: stored 5, requested 6"):
        run_study(replace(cfg, seed=6), tmp_path, resume=True, progress=False)
    with pytest.raises(ConfigError, match=r"task_config\.time_limit_s"):
        run_study(replace(cfg, task_config=TaskConfig(time_limit_s=0.7)), tmp_path, resume=True,
                  progress=False)  # fmt: skip
    (tmp_path / "foreign").mkdir()
    with sqlite3.connect(tmp_path / "foreign" / "study.db") as c:
        c.execute("CREATE TABLE x (y)")
    with pytest.raises(StoreError, match="not a cosurg study"):
        run_study(cfg, tmp_path / "foreign", resume=True, progress=False)
    # The LfD cache was used: one entry, reused on resume.
    assert len(list((tmp_path / "cache").glob("lfd-*.npz"))) == 1
    assert res.report_path == tmp_path / "report.html" and res.report_path.is_file()
    assert again.report_path is None


def test_recorded_hand_predictions_agree_with_the_tool_predictions() -> None:
    """In mode "none", Algorithm 2's tool predictions are tool + (predicted hand - hand)."""
    from cosurg.demos import load_bundled
    from cosurg.operators import SimulatedParticipant, sample_participants
    from cosurg.task.trajectory_follow import TrialSpec, run_trial

    ref = np.array(load_bundled(1).positions)
    task = TaskConfig(time_limit_s=1.5)
    dev = SimulatedParticipant(sample_participants(1, 0)[0])
    rec = run_trial(TrialSpec(ref, ref, "none", False, seed=3), dev, task)
    tool_before = np.vstack([ref[:1], rec.commanded[:-1]])
    online = rec.predicted - tool_before[:, None, :] + rec.hand[:, None, :]
    np.testing.assert_allclose(rec.predicted_hand, online, rtol=0, atol=1e-9)
    out = trial_outcome(rec, ref, task)
    assert out["n_ticks"] == rec.t.shape[0] and out["success"] == rec.success
    assert out["duration_s"] == pytest.approx(rec.t[-1] + task.period_s)
    assert out["alpha_mean"] == 0.0 and out["rule_switches"] == 0
    assert 0.0 < out["prediction_error_mm"] < 5.0


# ------------------------------------------------------------------ process life
needs_proc = pytest.mark.skipif(
    not Path("/proc/self/stat").exists(), reason="needs Linux /proc to find the workers"
)

_CODE = (
    "import sys\n"
    "from cosurg.study.protocol import StudyConfig\n"
    "from cosurg.lfd import IRLConfig\n"
    "from cosurg.task.config import TaskConfig\n"
    "from cosurg.study.runner import StudyTerminated, run_study\n"
    "try:\n"
    "    run_study({config}, {out!r}, progress=False, workers=2, report=False)\n"
    "except StudyTerminated as exc:\n"
    "    print(exc, file=sys.stderr)\n"
    "    sys.exit(143)\n"
)


def _state(pid: int) -> str | None:
    """Process state letter (R, S, Z, ...), or None if there is no such process."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    return stat.rsplit(")", 1)[1].split()[0]


def _children(pid: int) -> set[int]:
    out = set()
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.add(int(d.name))
    return out


def _alive(pids: set[int]) -> set[int]:
    return {p for p in pids if _state(p) not in (None, "Z", "X")}


def _done(db: Path) -> int:
    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as c:
            return int(c.execute("SELECT COUNT(*) FROM trials WHERE status = 'done'").fetchone()[0])
    except sqlite3.OperationalError:
        return 0  # not created or schema not committed yet


@needs_proc
@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["kill-9", "sigterm"])
def test_workers_die_with_the_parent_and_resume_is_identical(
    sig: signal.Signals, reference_run: Path, tmp_path: Path
) -> None:
    code = _CODE.format(config=SMALL.format(n=2, limit=3.0), out=str(tmp_path))
    proc = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE, text=True)
    db = tmp_path / "study.db"
    workers: set[int] = set()
    deadline = time.monotonic() + 180.0
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            workers |= _children(proc.pid)
            if _done(db) >= 2:
                break
            time.sleep(0.01)
        assert proc.poll() is None, f"study ended before the kill: {proc.stderr.read()!r}"  # type: ignore[union-attr]
        workers |= _children(proc.pid)
        spawned = {p for p in workers if "multiprocessing" in _cmdline(p)}
        assert len(spawned) >= 2, f"expected two spawn workers, saw {workers}"
        before = _done(db)
        os.kill(proc.pid, sig)
        _, err = proc.communicate(timeout=30.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if sig == signal.SIGKILL:
        assert proc.returncode == -signal.SIGKILL
    else:  # like Ctrl-C: a one-line message and a non-zero exit
        assert proc.returncode == 143, err
        lines = err.strip().splitlines()
        assert lines == ["terminated (SIGTERM); the finished trials are kept, --resume continues"]
    t_end = time.monotonic() + 5.0
    while _alive(spawned) and time.monotonic() < t_end:
        time.sleep(0.05)
    assert not _alive(spawned), f"workers left after 5 s: {_alive(spawned)}"
    kept = _done(db)
    assert kept >= before  # what was committed stays committed
    res = run_study(small(2, 3.0), tmp_path, resume=True, progress=False, workers=2, report=False)
    assert 0 < res.n_run == res.n_trials - kept
    assert _dump(db) == _dump(reference_run)


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


@needs_proc
def test_a_second_process_on_the_folder_stops_at_once(tmp_path: Path) -> None:
    """While a process holds the folder, ``cosurg study`` there exits 2 naming its pid."""
    with FolderLock(tmp_path):
        proc = subprocess.run(
            [sys.executable, "-m", "cosurg.cli", "study", "--participants", "1", "--out",
             str(tmp_path), "--resume"],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"pid {os.getpid()}" in lines[0], proc.stderr
    assert not (tmp_path / "cache").exists()  # refused before any IRL ran
    assert not (tmp_path / "study.db").exists()
    # Released: the lock can be taken again, and a stale lock file does not block.
    assert (tmp_path / ".lock").exists()
    with FolderLock(tmp_path):
        pass
