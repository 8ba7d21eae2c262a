"""A live session end to end without the page: the database it leaves is a study database."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cosurg.errors import ConfigError, StoreError
from cosurg.live.session import SessionConfig, participant_index, run_session
from cosurg.study import metrics as M
from cosurg.study.store import StudyStore


def test_participant_index_from_the_id():
    assert participant_index("P01") == 0
    assert participant_index("P7") == 6
    assert participant_index("site-b_12") == 11
    for bad in ("alice", "P0", ""):
        with pytest.raises(ConfigError, match="--participant"):
            participant_index(bad)


def test_single_trial_with_a_simulated_participant_is_recorded_as_a_study(out_dir):
    cfg = SessionConfig("P02", out_dir, device="simulated", protocol="single", task=2,
                        mode="auto", path=1, autostart=True, questionnaire=False,
                        viewer=False)  # fmt: skip
    res = run_session(cfg, log=lambda _s: None)
    assert (res.n_trials, res.n_done, res.n_aborted) == (1, 1, 0)
    with StudyStore.open(res.db_path) as store:
        (p,) = store.participants()
        assert p["id"] == "P02" and p["kind"] == "live" and p["params"]["device"] == "simulated"
        (row,) = store.trials()
        assert (row["status"], row["task"], row["mode"], row["path"]) == ("done", 2, "auto", 1)
        rec = store.samples(row["id"])
        ref = store.paths()[1]["planned_mm"]  # TaskConfig.reference = "planned" (shown)
        stats = json.loads(row["live_stats"])
    n = len(rec["t"])
    assert rec["held"].dtype == np.bool_ and rec["held"].shape == (n,) and not rec["held"].any()
    assert rec["period_error_s"].shape == (n,)
    # The loop's figures are those of the stored period errors.
    e = rec["period_error_s"]
    assert stats["n_ticks"] == n and stats["p50_s"] == pytest.approx(float(np.median(e)))
    assert stats["max_s"] == pytest.approx(float(e.max())) and stats["rate_hz"] == 100.0
    # Real time: tick k ran at k * 10 ms.
    np.testing.assert_allclose(rec["t"], 0.01 * np.arange(n))
    # Task 2: the 10 mm step is in the recorded hand from t = 3 s (|d| = 10 mm).
    d = np.array([row["disturbance_x_mm"], row["disturbance_y_mm"], row["disturbance_z_mm"]])
    assert np.linalg.norm(d) == pytest.approx(10.0)
    # The stored metrics are the study's metrics of the stored tool path.
    t = np.concatenate([[0.0], rec["t"] + 0.01])
    pos = np.vstack([ref[:1], rec["measured"]])
    assert row["path_error_mm2"] == pytest.approx(M.integrated_path_error(pos, t, ref)[1])
    if row["success"]:
        assert np.linalg.norm(rec["measured"][-1] - ref[-1]) <= 1.0
    # A second session into the same folder needs --resume.
    with pytest.raises(StoreError, match="--resume"):
        run_session(cfg, log=lambda _s: None)
    # Resumed: nothing pending, nothing rerun, the trial is unchanged.
    res2 = run_session(SessionConfig(**{**cfg.__dict__, "resume": True}), log=lambda _s: None)
    assert res2.n_done == 0
    with StudyStore.open(res.db_path) as store:
        np.testing.assert_array_equal(store.samples(row["id"])["measured"], rec["measured"])
    # The export of cosurg study works on it.
    from cosurg.study.export import export

    files = export(res.db_path, "csv", out_dir / "csv")
    assert any(f.name == "samples.csv" for f in files)


def test_participants_join_one_study_database(out_dir):
    """A lab runs P01, P02, ... into one --out: each session adds its participant."""
    common = dict(device="simulated", protocol="single", task=1, mode="none", path=1,
                  autostart=True, questionnaire=False, viewer=False)  # fmt: skip
    run_session(SessionConfig("P01", out_dir, **common), log=lambda _s: None)
    res = run_session(SessionConfig("P03", out_dir, **common), log=lambda _s: None)
    assert res.n_done == 1
    with StudyStore.open(res.db_path) as store:
        assert [(p["id"], p["idx"], p["kind"]) for p in store.participants()] == [
            ("P01", 0, "live"),
            ("P03", 2, "live"),
        ]
        rows = store.trials()
        assert [r["participant"] for r in rows] == ["P01", "P03"]
        assert len({r["id"] for r in rows}) == 2 and all(r["status"] == "done" for r in rows)
        # each participant keeps the seed of its own identity in the design
        assert rows[0]["seed"] != rows[1]["seed"]
    # Other options make another study: refused, naming what to do.
    with pytest.raises(ConfigError, match="configuration differs"):
        run_session(SessionConfig("P04", out_dir, **{**common, "rate_hz": 200.0}),
                    log=lambda _s: None)  # fmt: skip
