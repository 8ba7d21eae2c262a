"""A study with a fourth mode (``learned:FILE``): design, seeds, run, report, resume, bad input."""

from __future__ import annotations

import hashlib
import shutil
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cosurg.cli import main
from cosurg.control.learned import N_FEATURES, save_policy
from cosurg.errors import ConfigError, CosurgError
from cosurg.lfd import IRLConfig
from cosurg.study.protocol import MODES, LikertAnswer, StudyConfig, design, mode_order
from cosurg.study.runner import run_study
from cosurg.study.store import StudyStore
from cosurg.task.config import TaskConfig

ALPHA = 0.7  # the tiny policy's constant alpha: absolute action, output 0.4


def _tiny_policy(path: Path, out: float = 0.4) -> Path:
    """A hand-written policy whose output is ``out`` for every input: alpha = (out + 1) / 2."""
    w = [np.zeros((4, N_FEATURES)), np.zeros((1, 4))]
    b = [np.zeros(4), np.array([out])]
    return save_policy(path, w, b, action="absolute")


@pytest.fixture
def policy(tmp_path: Path) -> Path:
    return _tiny_policy(tmp_path / "tiny.npz")


def test_design_with_four_modes_keeps_the_paper_modes_seeds(policy: Path) -> None:
    three = design(StudyConfig(participants=4, seed=3))
    cfg = StudyConfig(participants=4, seed=3, modes=(*MODES, f"learned:{policy}"))
    assert cfg.mode_labels == (*MODES, "learned:tiny")
    four = design(cfg)
    assert len(four) == 4 * 2 * 4 * 4
    seeds = {(p.participant, p.task, p.mode, p.path): p.seed for p in four}
    assert all(seeds[(p.participant, p.task, p.mode, p.path)] == p.seed for p in three)
    assert len(set(seeds.values())) == len(seeds)
    # Williams' square for 4 modes: over 4 participants, each mode once in each position.
    rows = [mode_order(p, cfg.mode_labels) for p in range(4)]
    for pos in range(4):
        assert Counter(r[pos] for r in rows) == dict.fromkeys(cfg.mode_labels, 1)
    d = cfg.to_dict()
    assert d["modes"] == [*MODES, "learned:tiny"]
    assert d["mode_sha256"] == {"learned:tiny": hashlib.sha256(policy.read_bytes()).hexdigest()}


def test_likert_answer_accepts_an_added_mode() -> None:
    assert LikertAnswer("P1", "learned:tiny", 1, "efficiency", 3).mode == "learned:tiny"
    for bad in ("learned:", "learnt:tiny", "manual"):
        with pytest.raises(CosurgError, match="mode"):
            LikertAnswer("P1", bad, 1, "efficiency", 3)


def test_bad_modes_are_one_line_errors(
    tmp_path: Path, policy: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    other = _tiny_policy(tmp_path / "other" / "tiny.npz", 0.0)
    cases = {
        "none,fuzzy": "fuzzy",
        f"none,learned:{tmp_path / 'missing.npz'}": "missing.npz",
        "none,auto,none": "'none' given twice",
        f"auto,learned:{policy},learned:{other}": "'learned:tiny' given twice",
        "none,,auto": "--modes",
        "": "--modes",
    }
    for text, what in cases.items():
        assert main(["study", "--out", str(tmp_path / "s"), "--modes", text]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and what in err, (text, err)
    assert not (tmp_path / "s").exists()  # nothing ran
    with pytest.raises(ConfigError, match="modes"):
        StudyConfig(modes=())


@pytest.mark.slow
def test_four_mode_study_report_and_resume(tmp_path: Path, policy: Path) -> None:
    base = StudyConfig(
        participants=1, seed=5, paths=(1,), irl=IRLConfig(iterations=10),
        curve_episodes_deep=20, curve_episodes_linear=20,
        task_config=TaskConfig(time_limit_s=1.5, disturbance_t_s=0.5),
    )  # fmt: skip
    three = run_study(base, tmp_path / "three", progress=False, workers=1, report=False)
    shutil.copytree(tmp_path / "three" / "cache", tmp_path / "four" / "cache")  # same paths
    four_cfg = replace(base, modes=(*MODES, f"learned:{policy}"))
    four = run_study(four_cfg, tmp_path / "four", progress=False, workers=1)
    assert (three.n_trials, four.n_trials) == (6, 8)

    keys = ("seed", "path_error_mm_s", "completion_time_s", "ldlj", "alpha_mean")
    with StudyStore.open(three.db_path) as s3, StudyStore.open(four.db_path) as s4:
        old = {(r["task"], r["mode"], r["path"]): [r[k] for k in keys] for r in s3.trials()}
        rows = s4.trials()
        new = {(r["task"], r["mode"], r["path"]): [r[k] for k in keys] for r in rows}
        assert {k: new[k] for k in old} == old  # the paper's modes: same seeds, same results
        learned = [r for r in rows if r["mode"] == "learned:tiny"]
        assert [r["task"] for r in learned] == [1, 2]
        for r in learned:  # the policy file's constant alpha, in every tick
            np.testing.assert_array_equal(s4.samples(r["id"])["alpha"], ALPHA)
    html = four.report_path.read_text(encoding="utf-8")  # type: ignore[union-attr]
    assert "learned:tiny: median [IQR]" in html  # the statistics over all four modes
    assert "Dunn auto–learned:tiny" in html and "The added modes against the paper" in html

    # Resume refuses a different file under the same name.
    _tiny_policy(policy, 0.0)
    with pytest.raises(ConfigError, match="mode_sha256"):
        run_study(replace(base, modes=four_cfg.modes), tmp_path / "four", resume=True,
                  progress=False, workers=1)  # fmt: skip
