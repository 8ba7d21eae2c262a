"""The reference path (issue 11 §1): shown to the operator, measured against, reported."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np
import pytest

from cosurg.errors import ConfigError
from cosurg.operators import sample_participants
from cosurg.study.metrics import integrated_path_error
from cosurg.study.protocol import StudyConfig, TrialPlan
from cosurg.study.runner import _run_one
from cosurg.task.config import TaskConfig
from cosurg.task.trajectory_follow import bundled_path


def test_reference_default_and_validation() -> None:
    assert TaskConfig().reference == "planned"
    demo, planned = np.zeros((2, 3)), np.ones((2, 3))
    assert TaskConfig().shown_path(demo, planned) is planned
    assert TaskConfig(reference="demonstration").shown_path(demo, planned) is demo
    with pytest.raises(ConfigError, match="task reference: expected one of"):
        TaskConfig(reference="demo")
    with pytest.raises(ConfigError, match="ldlj_lowpass_hz"):
        StudyConfig(ldlj_lowpass_hz=60.0)  # above fs/2 = 50 Hz at 10 ms
    assert StudyConfig(ldlj_lowpass_hz=None).to_dict()["ldlj_lowpass_hz"] is None


@pytest.mark.parametrize("reference", ["planned", "demonstration"])
def test_trial_follows_and_is_measured_against_the_path_shown(reference: str) -> None:
    demo, planned = bundled_path(1)
    task = TaskConfig(time_limit_s=2.0, reference=reference)
    shown = planned if reference == "planned" else demo
    plan = TrialPlan(id=1, participant="P1", task=1, mode="none", path=1, order=1, seed=5)
    params = asdict(sample_participants(1, 0)[0])
    _, samples, out = _run_one(
        plan, task, {"reference_mm": demo, "planned_mm": planned}, params, None
    )
    t = np.concatenate([[0.0], samples["t"] + task.period_s])
    p = np.vstack([shown[:1], samples["measured"]])
    expected = integrated_path_error(p, t, shown).time_mm_s
    assert out["path_error_mm_s"] == pytest.approx(expected, rel=1e-12)
    other = demo if reference == "planned" else planned
    assert out["path_error_mm_s"] != pytest.approx(
        integrated_path_error(p, t, other).time_mm_s, rel=1e-3
    )
