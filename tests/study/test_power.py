"""cosurg power: ranges checked before any work; power is the fraction of studies reproducing."""

from __future__ import annotations

import csv
import fcntl
import json
import shutil
from pathlib import Path

import pytest

from cosurg.cli import main
from cosurg.errors import ConfigError
from cosurg.lfd import IRLConfig
from cosurg.study.paths import learn_paths
from cosurg.study.power import DEFAULT_FINDINGS, parse_range
from cosurg.study.protocol import StudyConfig
from cosurg.study.sweep_output import wilson

TINY = """
[base]
"study.paths" = [1]
"study.tasks" = [1]
"study.irl.iterations" = 10
"study.curve_episodes_deep" = 20
"study.curve_episodes_linear" = 20
"task.time_limit_s" = 1.0
"""


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--participants", "10..3"], "expected A..B with 1 <= A <= B"),
        (["--participants", "0..3"], "expected A..B with 1 <= A <= B"),
        (["--participants", "three"], "expected A..B, A..B:STEP, N,N,... or N (e.g. 3..20)"),
        (["--participants", "3..5", "--finding", "auto_wins"], "--finding: 'auto_wins'"),
        (["--participants", "3..5", "--studies", "0"], "--studies: 0"),
        (["--participants", "3..5", "--executor", "ray", "--ray-address", "127.0.0.1:9"], "9"),
    ],
)
def test_bad_input_fails_in_one_line_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    if "ray" in argv:
        pytest.importorskip("ray", reason="ray is not importable")
    assert main(["power", "--out", str(tmp_path / "o"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err, err
    assert not (tmp_path / "o" / "studies").exists()


def test_parse_range() -> None:
    assert parse_range("3..6") == (3, 4, 5, 6)
    assert parse_range("4") == (4,)
    assert parse_range("4..20:4") == (4, 8, 12, 16, 20) and parse_range("3..8:4") == (3, 7)
    assert parse_range("10, 5,5..6") == (5, 6, 10)
    for bad in ("10..3", "0..3", "3..9:0", "3-9", "", "5,,6"):
        with pytest.raises(ConfigError, match="--participants"):
            parse_range(bad)
    assert "lms_prediction_error" in DEFAULT_FINDINGS and "irl_convergence" not in DEFAULT_FINDINGS


@pytest.mark.slow
def test_power_is_the_fraction_of_studies_reproducing(
    tmp_path: Path, tmp_path_factory: pytest.TempPathFactory, capsys: pytest.CaptureFixture[str]
) -> None:
    root = tmp_path_factory.getbasetemp().parent  # path 1 learned once per run, seed 0
    cfg = StudyConfig(
        participants=1, paths=(1,), tasks=(1,), irl=IRLConfig(iterations=10),
        curve_episodes_deep=20, curve_episodes_linear=20,
    )  # fmt: skip
    with (root / "tiny-lfd-cache.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        learn_paths(cfg, root / "tiny-lfd-cache")
    out = tmp_path / "p"
    shutil.copytree(root / "tiny-lfd-cache", out / "cache")
    (tmp_path / "tiny.toml").write_text(TINY)
    argv = [
        "power", "--participants", "1..2", "--studies", "3", "--out", str(out), "--workers",
        "1", "--config", str(tmp_path / "tiny.toml"), "--finding", "lms_prediction_error",
        "path_error_auto_vs_none",
    ]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "lms_prediction_error: smallest N with power >= 0.8:" in printed
    rows = list(csv.DictReader((out / "power.csv").open()))
    assert [(r["finding"], r["participants"]) for r in rows] == [
        ("lms_prediction_error", "1"), ("lms_prediction_error", "2"),
        ("path_error_auto_vs_none", "1"), ("path_error_auto_vs_none", "2"),
    ]  # fmt: skip
    for r in rows:  # recomputed from the stored studies
        point = int(r["participants"]) - 1
        verdicts = [
            json.loads((out / "studies" / f"p{point:04d}-s{k:04d}.json").read_text())["verdicts"]
            for k in range(3)
        ]
        k = sum(v[r["finding"]] == "reproduced" for v in verdicts)
        assert float(r["power"]) == k / 3
        assert (float(r["power_lo"]), float(r["power_hi"])) == pytest.approx(wilson(k, 3))
    assert "data:image/png;base64," in (out / "power.html").read_text()
