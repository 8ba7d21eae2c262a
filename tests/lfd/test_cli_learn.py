"""cosurg learn: failed learning is reported, --joint, the memory check (issue 10)."""

import json

import numpy as np

from cosurg.cli import main
from cosurg.demos.shapes import uturn


def test_failed_learning_warns_and_marks_the_summary(tmp_path, capsys):
    f = uturn(40.0).save(tmp_path / "uturn.csv")
    out = tmp_path / "o"
    # One update cannot learn the detour: the greedy path cuts across the U.
    rc = main(["learn", "--demo", str(f), "--algo", "linear", "--iterations", "1",
               "--out", str(out)])  # fmt: skip
    assert rc == 0
    err = capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())["linear"]
    assert s["ok"] is False and s["demo_match"] < 0.9
    assert "warning" in err and "uturn.csv" in err and f"demo_match {s['demo_match']:.2f}" in err
    assert s["repro_mean_mm"] > 1.0  # the cut corner lies far from the demonstration


def test_learned_route_is_ok_with_sub_mm_reproduction(tmp_path, capsys):
    f = uturn(25.0).save(tmp_path / "u.csv")
    out = tmp_path / "o"
    assert main(["learn", "--demo", str(f), "--algo", "linear", "--out", str(out)]) == 0
    assert "warning" not in capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())["linear"]
    assert s["ok"] is True and s["demo_match"] >= 0.95
    assert s["repro_mean_mm"] <= 0.3 and s["repro_max_mm"] <= 0.8
    assert (out / "linear" / "demonstrations.npz").is_file()


def test_joint_learning_writes_one_summary_per_demonstration(tmp_path):
    d = uturn(25.0)
    p = d.positions.copy()
    p[:150] += np.linspace([0.0, -4.0, 0.0], [0.0, 0.0, 0.0], 150)
    a = d.save(tmp_path / "a.csv")
    b = type(d)(d.t, p).save(tmp_path / "b.csv")
    out = tmp_path / "j"
    rc = main(["learn", "--demo", str(a), "--demo", str(b), "--joint", "--algo", "linear",
               "--out", str(out)])  # fmt: skip
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())["linear"]
    assert set(s["per_demo"]) == {str(a), str(b)}
    assert s["demo_match"] == min(v["demo_match"] for v in s["per_demo"].values())
    assert (out / "linear" / "learned_path_1.csv").is_file()
    assert (out / "linear" / "learned_path_2.csv").is_file()
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["joint"] is True and cfg["demos"] == [str(a), str(b)]


def test_too_large_grid_is_one_line_and_exit_2(tmp_path, capsys):
    rc = main(["learn", "--demo", "bundled:1", "--grid", "100000", "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert "grid 100000x100000x100000" in err[0] and "GB" in err[0]


def test_joint_needs_two_demonstrations(tmp_path, capsys):
    assert main(["learn", "--demo", "bundled:1", "--joint", "--out", str(tmp_path)]) == 2
    assert "--joint" in capsys.readouterr().err
