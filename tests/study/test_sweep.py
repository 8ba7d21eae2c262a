"""cosurg sweep: spec checks before any work, outputs, seeds, crash-safe resume."""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from cosurg.cli import main
from cosurg.lfd import IRLConfig
from cosurg.study.findings import FINDINGS
from cosurg.study.paths import learn_paths
from cosurg.study.protocol import StudyConfig
from cosurg.study.summary import StudyTask, run_summary_study
from cosurg.study.sweep import study_seed
from cosurg.study.sweep_output import aggregate, load_sweep, sweep_html, wilson
from cosurg.study.sweep_spec import load_spec

BASE = """
[sweep]
studies = 2
seed = 0

[base]
"study.participants" = 1
"study.paths" = [1]
"study.tasks" = [1]
"study.irl.iterations" = 10
"study.curve_episodes_deep" = 20
"study.curve_episodes_linear" = 20
"task.time_limit_s" = 1.0
"""
AXIS = """
[[axis]]
name = "simple_alpha"
field = "task.shared.arbitration.alpha"
values = [0.2, 0.5]
"""


def _tiny_config() -> StudyConfig:
    return StudyConfig(
        participants=1,
        paths=(1,),
        tasks=(1,),
        irl=IRLConfig(iterations=10),
        curve_episodes_deep=20,
        curve_episodes_linear=20,
    )


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Path 1 learned once for this run (shared by the xdist workers), seed 0."""
    root = tmp_path_factory.getbasetemp().parent
    with (root / "tiny-lfd-cache.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        learn_paths(_tiny_config(), root / "tiny-lfd-cache")
    return root / "tiny-lfd-cache"


def _spec(tmp: Path, text: str) -> Path:
    p = tmp / "spec.toml"
    p.write_text(text)
    return p


def _out(tmp: Path, cache: Path, name: str = "out") -> Path:
    out = tmp / name
    shutil.copytree(cache, out / "cache")
    return out


@pytest.mark.parametrize(
    ("axis", "message"),
    [
        ('field = "task.shared.horizn"\nvalues = [5]', "unknown field 'horizn'"),
        ('field = "task.shared.horizon"\nvalues = ["ten"]', "expected an integer, got 'ten'"),
        ('field = "task.shared.arbitration.alpha"\nvalues = [1.5]', "expected a value in [0, 1]"),
        ('field = "participants.noise_scale"\nvalues = [-1]', "expected a finite value >= 0"),
        ('field = "task.reference"\nvalues = []', "empty values"),
        ('grid = { "task.shared.horizon" = [5], "task.period_s" = [] }', "empty grid"),
        ('field = "task.shared"\nvalues = [1]', "is a section"),
        ('field = "physics.g"\nvalues = [1]', "starting with study, task, participants"),
    ],
)
def test_bad_specs_fail_in_one_line_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], axis: str, message: str
) -> None:
    spec = _spec(tmp_path, BASE + f'\n[[axis]]\nname = "a"\n{axis}\n')
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err and "spec.toml: axis 'a'" in err
    assert not (tmp_path / "o").exists()  # nothing was started


def test_grids_and_linked_fields_make_unique_points(tmp_path: Path) -> None:
    spec = _spec(
        tmp_path,
        BASE + AXIS + '[[axis]]\nname = "g"\ngrid = { "task.shared.horizon" = [5, 10], '
        '"participants.noise_scale" = [1, 4] }\n'
        '[[axis]]\nname = "t"\nfields = ["task.period_s", "task.shared.horizon"]\n'
        "values = [[0.01, 10], [0.005, 20]]\n",
    )
    s = load_spec(spec, studies=3)
    # base (alpha 0.5, horizon 10, noise 1) is shared by all three axes
    assert [a.points for a in s.axes] == [(0, 1), (2, 3, 1, 4), (1, 5)]
    assert s.axes[1].shape == (2, 2) and s.studies == 3
    assert s.points[5].setup.study.task_config.shared.horizon == 20
    assert s.points[5].setup.study.task_config.period_s == 0.005


def test_wilson_interval_matches_the_formula() -> None:
    lo, hi = wilson(8, 10)  # textbook value: 0.490 .. 0.943
    assert (round(lo, 3), round(hi, 3)) == (0.490, 0.943)
    assert wilson(0, 3)[0] == 0.0 and wilson(3, 3)[1] == 1.0  # exactly, not 5.6e-17


def _records(out: Path) -> dict[str, dict[str, Any]]:
    recs = {}
    for f in sorted((out / "studies").glob("*.json")):
        r = json.loads(f.read_text())
        r.pop("wall_s")
        recs[f.stem] = r
    return recs


@pytest.mark.slow
def test_sweep_outputs_seeds_and_resume(tmp_path: Path, cache: Path) -> None:
    spec = _spec(tmp_path, BASE + AXIS)
    out = _out(tmp_path, cache)
    argv = ["sweep", str(spec), "--out", str(out), "--workers", "1"]
    assert main(argv) == 0
    recs = _records(out)
    assert sorted(recs) == ["p0000-s0000", "p0000-s0001", "p0001-s0000", "p0001-s0001"]
    for key, r in recs.items():
        assert r["seed"] == study_seed(0, int(key[1:5]), int(key[7:]))
    import pyarrow.parquet as pq

    table = pq.read_table(out / "studies.parquet").to_pylist()
    assert len(table) == 4 and {"verdict.path_error_auto_vs_none", "label"} <= set(table[0])
    html = (out / "summary.html").read_text()
    assert "data:image/png;base64," in html and "simple_alpha" in html
    sw = load_sweep(out)  # as the study report reads it back
    assert sw.base_point == 1 and sw.studies == 2  # alpha 0.5 is the base's own value
    assert len(sw.rows) == 2 * len(FINDINGS) and sw.labels[0].endswith("alpha=0.2")

    # one study recomputed alone equals the stored one
    s = load_spec(spec)
    pt = s.points[1]
    paths = learn_paths(pt.setup.study, out / "cache")
    config = replace(pt.setup.study, seed=study_seed(0, 1, 1))
    again = run_summary_study(StudyTask("p0001-s0001", config, paths))
    assert again.verdicts == recs["p0001-s0001"]["verdicts"]
    assert json.loads(json.dumps(list(again.trials))) == recs["p0001-s0001"]["trials"]

    assert main(argv) == 2  # already there, no --resume
    (out / "studies" / "p0001-s0000.json").unlink()
    before = (out / "studies" / "p0000-s0000.json").stat().st_mtime_ns
    assert main([*argv, "--resume"]) == 0
    assert _records(out) == recs
    assert (out / "studies" / "p0000-s0000.json").stat().st_mtime_ns == before  # not rerun
    # a larger K on resume adds studies and reruns none; another seed is another sweep
    assert main([*argv, "--resume", "--studies", "3"]) == 0
    more = _records(out)
    assert sorted(set(more) - set(recs)) == ["p0000-s0002", "p0001-s0002"]
    assert all(more[k] == recs[k] for k in recs)
    assert json.loads((out / "manifest.json").read_text())["studies"] == 3
    assert main([*argv, "--resume", "--seed", "1"]) == 2


@pytest.mark.slow
def test_killed_mid_sweep_resume_loses_no_finished_study(tmp_path: Path, cache: Path) -> None:
    spec = _spec(tmp_path, BASE.replace("studies = 2", "studies = 6") + AXIS)
    ref = _out(tmp_path, cache, "ref")
    assert main(["sweep", str(spec), "--out", str(ref), "--workers", "1"]) == 0
    out = _out(tmp_path, cache)
    cmd = [sys.executable, "-m", "cosurg.cli", "sweep", str(spec), "--out", str(out)]
    proc = subprocess.Popen([*cmd, "--workers", "1"], stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if len(list((out / "studies").glob("*.json"))) >= 2:
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the sweep ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    finished = _records(out)
    assert 2 <= len(finished) < 12, len(finished)  # killed mid-sweep
    assert all(finished[k] == v for k, v in _records(ref).items() if k in finished)
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "1", "--resume"]) == 0
    assert _records(out) == _records(ref)


def test_summary_page_has_a_plot_and_a_table_per_axis(tmp_path: Path) -> None:
    spec = _spec(
        tmp_path,
        '[[axis]]\nname = "g"\ngrid = { "task.shared.horizon" = [5, 10], '
        '"participants.noise_scale" = [1, 4, 2] }\n' + AXIS,
    )
    s = load_spec(spec)
    names = ["path_error_auto_vs_none", "irl_convergence"]
    rows = aggregate(
        [
            {"point": p.index, "verdicts": {n: v for n in names}, "effects": {n: e for n in names}}
            for p in s.points
            for v, e in (("reproduced", 0.5), ("not reproduced", 0.1))
        ],
        names,
    )
    page = sweep_html(s, rows, names, 1.0)
    assert page.count("<img") == 2 and page.count("<table>") == 2
    assert "1/2 = 0.50" in page and "d 0.30 [" in page  # mean of 0.5 and 0.1, t CI


def test_shipped_paper_gaps_result_is_consistent() -> None:
    """The sweep result that `make demo` shows: its points.csv agrees with its per-study
    table, and with the spec it came from."""
    import pyarrow.parquet as pq

    d = Path(__file__).parents[2] / "sweeps" / "results" / "paper_gaps"
    sw = load_sweep(d)
    spec = load_spec(d.parents[1] / "paper_gaps.toml")
    assert [p.label for p in spec.points] == [sw.labels[i] for i in range(len(sw.labels))]
    assert sw.studies == spec.studies and sw.seed == spec.seed and sw.base_point == 0
    rows = pq.read_table(d / "studies.parquet").to_pylist()
    assert len(rows) == len(spec.points) * spec.studies
    for r in sw.rows:
        verdicts = [s[f"verdict.{r['finding']}"] for s in rows if s["point"] == r["point"]]
        assert len(verdicts) == r["studies"] == spec.studies
        assert verdicts.count("reproduced") == r["reproduced"]
        assert (r["fraction_lo"], r["fraction_hi"]) == pytest.approx(
            wilson(r["reproduced"], r["studies"]), abs=1e-12
        )
