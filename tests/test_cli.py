"""The command line: outputs, one-line errors with exit status 2."""

import json
import subprocess
import sys

import numpy as np
import pytest

from cosurg.cli import main
from cosurg.demos import load


def run(*args):
    return subprocess.run(
        [sys.executable, "-m", "cosurg.cli", *args], capture_output=True, text=True, timeout=300
    )


def test_learn_writes_every_output_and_plan_reads_it(tmp_path, capsys):
    out = tmp_path / "learn"
    assert (
        main(["learn", "--demo", "bundled:3", "--algo", "both", "--out", str(out), "--seed", "3"])
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) == {"deep", "linear"}
    for algo, entry in summary.items():
        for key in (
            "success_rate",
            "reached_target",
            "demo_match",
            "convergence_episode",
            "wall_s",
            "estimator",
        ):
            assert key in entry
        assert entry["reached_target"] and entry["demo_match"] >= 0.9
        d = out / algo
        assert np.load(d / "reward.npy").shape == (22, 22, 22)
        assert np.load(d / "q.npy").shape == (22**3, 26)
        hist = np.loadtxt(d / "history.csv", delimiter=",", skiprows=1)
        assert hist.shape[1] == 6 and (d / "history.csv").read_text().startswith("episode,return")
        path = load(d / "learned_path.csv")  # a valid demonstration file
        assert len(path.t) >= 2
    assert (out / "learning_curves.png").stat().st_size > 1000
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["seed"] == 3 and cfg["irl"]["estimator"] == "exact"
    assert "outputs:" in capsys.readouterr().out

    plan = tmp_path / "plan"
    assert main(["plan", "--policy", str(out), "--out", str(plan)]) == 0
    p = load(plan / "planned_path.csv")
    assert np.linalg.norm(p.positions[-1] - p.positions[0]) > 10
    assert (plan / "planned_path.png").stat().st_size > 1000


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["learn", "--demo", "missing.csv", "--out", "x"], "missing.csv"),
        (["learn", "--demo", "bundled:9", "--out", "x"], "bundled:9"),
        (["plan", "--policy", ".", "--out", "x"], "policy.json"),
        (["plan", "--policy", ".", "--out", "x", "--start", "1,2"], "--start"),
        (["learn", "--demo", "bundled:1", "--out", "x", "--seed", "-1"], "seed"),
        (["learn", "--demo", "bundled:1", "--out", "afile"], "afile"),
        (["study", "--participants", "1", "--out", "afile"], "afile"),
    ],
)
def test_user_errors_are_one_line_and_exit_2(tmp_path, args, needle):
    (tmp_path / "afile").write_text("not a directory")
    r = subprocess.run(
        [sys.executable, "-m", "cosurg.cli", *args],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr


def test_bad_demo_file_error_names_row_and_field(tmp_path):
    f = tmp_path / "bad.csv"
    f.write_text("t,x,y,z\n0,1,1,1\n0.01,1,nan,1\n")
    r = run("learn", "--demo", str(f), "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    assert "row 3" in r.stderr and "'y'" in r.stderr
