"""Summary-only studies equal the full recording, trial by trial, and decide the same findings."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cosurg.lfd import IRLConfig
from cosurg.operators import sample_participants
from cosurg.study.findings import evaluate_findings
from cosurg.study.inputs import ReportInputs
from cosurg.study.paths import learn_paths
from cosurg.study.protocol import StudyConfig
from cosurg.study.runner import run_study
from cosurg.study.store import StudyStore
from cosurg.study.summary import ParticipantModel, StudyTask, participants_for, run_summary_study
from cosurg.task.config import TaskConfig


def tiny(seed: int = 5) -> StudyConfig:
    """1 participant, 2 paths, 2 tasks: 12 trials of at most 2 s, cheap IRL."""
    return StudyConfig(
        participants=1,
        seed=seed,
        paths=(1, 2),
        irl=IRLConfig(iterations=10),
        curve_episodes_deep=20,
        curve_episodes_linear=20,
        task_config=TaskConfig(time_limit_s=2.0, disturbance_t_s=0.5),
    )


def _same(a: Any, b: Any) -> bool:
    """Stored value (NaN as NULL, bool as 0/1) against the summary's value, exactly."""
    if a is None or b is None:
        return (a is None or math.isnan(a)) and (b is None or math.isnan(b))
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    return float(a) == float(b) or (math.isnan(float(a)) and math.isnan(float(b)))


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("full")
    run_study(tiny(), out, progress=False, workers=1, report=False)
    return out


@pytest.mark.slow
def test_summary_rows_equal_the_full_recording(recorded: Path) -> None:
    config = tiny()
    paths = learn_paths(config, recorded / "cache")
    summary = run_summary_study(StudyTask("s", config, paths))
    with StudyStore.open(recorded / "study.db") as store:
        rows = store.trials(status="done")
        numbers = ReportInputs.from_store(store, config, paths, 0.0).numbers()
    assert len(rows) == len(summary.trials) == 12
    for stored, mine in zip(rows, summary.trials, strict=True):
        for col, v in mine.items():
            assert _same(stored[col], v), (stored["id"], col, stored[col], v)
    assert summary.verdicts == {f.name: f.verdict for f in evaluate_findings(numbers)}
    assert all(k.startswith(("t1.", "t2.", "n_", "success")) for k in summary.metrics)


def test_noise_scale_scales_noise_and_tremor_only() -> None:
    base = sample_participants(3, 7)
    scaled = participants_for(StudyConfig(participants=3, seed=7), ParticipantModel(2.0))
    for a, b in zip(base, scaled, strict=True):
        assert b.sdn_coef == 2.0 * a.sdn_coef
        assert b.tremor_rms_hand_mm == 2.0 * a.tremor_rms_hand_mm
        assert (a.delay_s, a.speed_mm_s, a.tremor_hz) == (b.delay_s, b.speed_mm_s, b.tremor_hz)
    assert participants_for(StudyConfig(participants=3, seed=7), ParticipantModel()) == base


def test_tasks_are_reused_within_a_memory_bound(monkeypatch: pytest.MonkeyPatch) -> None:
    from cosurg.study import summary
    from cosurg.task.trajectory_follow import TrialSpec

    ref = np.c_[np.linspace(10, 60, 60), np.linspace(10, 40, 60), np.full(60, 30.0)]
    cfg = TaskConfig(time_limit_s=2.0)
    monkeypatch.setattr(summary, "_TASKS", type(summary._TASKS)())
    specs = [TrialSpec(ref, ref, mode, False, 1) for mode in ("none", "simple", "auto")]
    first = summary._task(specs[0], cfg)
    size = summary._TASKS[next(iter(summary._TASKS))][1]
    monkeypatch.setattr(summary, "_MAX_TASK_BYTES", 2 * size)
    assert summary._task(TrialSpec(ref.copy(), ref.copy(), "none", False, 9), cfg) is first
    second = summary._task(specs[1], cfg)
    summary._task(specs[2], cfg)  # evicts the least recently used: the first
    assert len(summary._TASKS) == 2
    assert summary._task(specs[1], cfg) is second
    assert summary._task(specs[0], cfg) is not first
