"""Tests for cosurg.study.report: a self-contained report, findings decided from the data."""

from __future__ import annotations

import base64
import dataclasses
import math
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cosurg.errors import CosurgError
from cosurg.lfd import IRLHistory, IRLSummary
from cosurg.planning import SmoothingComparison
from cosurg.study.findings import evaluate_findings
from cosurg.study.paths import IRLRun, LearnedPath
from cosurg.study.report import (
    SECTIONS,
    LikertAnswer,
    ReportInputs,
    Representative,
    build_report,
)

MODES = ("none", "simple", "auto")

# Findings, by their first words, as build_report titles them.
PATH_VS_NONE = "Auto has less path error than none"
PATH_VS_SIMPLE = "Auto has less path error than simple"
FASTER = "Simple is faster than auto"
CONVERGENCE = "Deep IRL converges faster"
SUCCESS = "Both IRL policies reach"
CURVATURE = "Convolution + cubic spline"
PREDICTION = "The LMS predicts"
SMOOTH_DIST = "Auto is smoother"
NO_EFFECT = "The mode has no effect"


def make_trials(seed: int = 0, auto_shift_task2: float = -40.0) -> list[dict[str, Any]]:
    """5 participants x 2 tasks x 3 modes x 4 trials with planted effects.

    Path error: auto is 40 mm·s below none (and 20 below simple) in task 1; in task 2
    by ``auto_shift_task2``. Completion time: simple is slower than auto (the paper's
    "simple faster" is planted absent). Two auto trials of task 1 never reach the target.
    """
    rng = np.random.default_rng(seed)
    base = {"none": 60.0, "simple": 40.0, "auto": 20.0}
    rows = []
    order = 0
    for p in range(1, 6):
        for task in (1, 2):
            for mode in MODES:
                for path in range(1, 5):
                    order += 1
                    pe = base[mode] if mode != "auto" or task == 1 else 60.0 + auto_shift_task2
                    ct = 12.0 if mode == "simple" else 9.0
                    rows.append(
                        {
                            "participant": f"P{p}",
                            "task": task,
                            "mode": mode,
                            "path": path,
                            "order": order,
                            "success": True,
                            "completion_time_s": ct + rng.normal(0.0, 0.5),
                            "path_error_mm_s": pe + rng.normal(0.0, 3.0),
                            "path_error_mm2": 2.0 * pe + rng.normal(0.0, 3.0),
                            "ldlj": -8.0 + rng.normal(0.0, 0.5),
                            "sparc": -2.0 + rng.normal(0.0, 0.1),
                            "prediction_error_hand_mm": (phand := 0.8 + rng.normal(0.0, 0.05)),
                            "prediction_error_mm": 0.2 * phand,
                            "alpha_mean": 0.4 if mode == "auto" else 0.0,
                            "alpha_share_above_half": 0.2 if mode == "auto" else 0.0,
                            "rule_switches": 3 if mode == "auto" else 0,
                        }
                    )
    auto1 = [r for r in rows if r["task"] == 1 and r["mode"] == "auto"]
    auto1[0]["completion_time_s"] = math.nan
    auto1[5]["completion_time_s"] = None
    auto1[0]["success"] = auto1[5]["success"] = False
    return rows


def make_history(n: int, converge_at: int, rng: np.random.Generator) -> IRLHistory:
    ep = np.arange(1, n + 1, dtype=np.float64)
    ret = np.where(ep < converge_at, -20.0 + 30.0 * ep / converge_at, 10.0)
    ret = ret + rng.normal(0.0, 0.05, n)
    return IRLHistory(ep, ret, np.exp(-ep / converge_at), 1e-3 * ep, np.full(n, 0.9),
                      np.ones(n, bool))  # fmt: skip


def summary(success: float, conv: int, est: str, algo: str = "deep") -> IRLSummary:
    return IRLSummary(algo=algo, estimator=est, success_rate=success, reached_target=True,
                      demo_match=0.9, paper_return=0, convergence_episode=conv, wall_s=1.5,
                      updates=conv, demo_cells=40)  # fmt: skip


def with_summary(lp: LearnedPath, est: str, algo: str, **changes: Any) -> LearnedPath:
    """``lp`` with one run's summary changed."""
    runs = dict(lp.runs(est))
    runs[algo] = IRLRun(dataclasses.replace(runs[algo].summary, **changes), runs[algo].history)
    return dataclasses.replace(lp, **{est: runs})


def make_inputs(**changes: Any) -> ReportInputs:
    rng = np.random.default_rng(1)
    s = np.linspace(0.0, 1.0, 25)
    raw = np.round(np.c_[250 + 20 * s, -20 + 10 * np.sin(3 * s), 365 + 12 * s] / 2.5) * 2.5
    from cosurg.planning import smooth_path

    smooth = smooth_path(raw)
    t = np.arange(0.0, 6.0, 0.01)
    rule = np.where((t > 3.0) & (t < 4.0), 2, np.where(t > 4.0, 1, 0)).astype(np.int8)
    alpha = np.clip(0.2 + 0.3 * rule + 0.05 * np.sin(5 * t), 0.0, 1.0)
    idx = np.linspace(0, len(smooth) - 1, t.size)
    measured = np.column_stack(
        [np.interp(idx, np.arange(len(smooth)), smooth[:, k]) for k in range(3)]
    )
    measured[t > 3.0] += np.array([0.0, 0.0, 2.0])
    inputs = ReportInputs(
        study={
            "config": {"participants": 5, "modes": list(MODES), "dt_s": 0.01},
            "seed": 7,
            "version": "0.1.0",
            "n_participants": 5,
            "wall_time_s": 42.0,
            "n_trials": 120,
        },
        trials=make_trials(),
        paths={
            1: LearnedPath(
                index=1,
                cache_key="k",
                reference_mm=smooth + 0.5,
                raw_mm=raw,
                planned_mm=smooth,
                reached=True,
                curvature=SmoothingComparison(linear_mm=0.2, cubic_mm=0.6, conv_cubic_mm=1.4),
                exact={
                    "deep": IRLRun(summary(0.8, 30, "exact"), make_history(30, 10, rng)),
                    "linear": IRLRun(
                        summary(0.9, 60, "exact", "linear"), make_history(60, 20, rng)
                    ),
                },  # fmt: skip
                # Deep converges at 500, linear at 4000: the convergence finding holds.
                # Success 50% / 90%: below the paper's 68.9% for deep, so not reproduced.
                sampled={
                    "deep": IRLRun(summary(0.5, 500, "sampled"), make_history(5000, 500, rng)),
                    "linear": IRLRun(
                        summary(0.9, 4000, "sampled", "linear"), make_history(5000, 4000, rng)
                    ),
                },  # fmt: skip
            )
        },
        representative=Representative(
            participant="P3",
            task=2,
            mode="auto",
            path=2,
            trial_id=1,
            disturbance_t_s=3.0,
            t=t,
            alpha=alpha,
            rule=rule,
            measured=measured,
            hand=measured,
            reference_mm=smooth + 0.5,
            planned_mm=smooth,
        ),
        questionnaire=[],
    )
    return dataclasses.replace(inputs, **changes)


class _Doc(HTMLParser):
    """Collects tags, attributes, h2 headings, section texts and table rows."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.h2: list[str] = []
        self.sections: dict[str, str] = {}
        self.findings: list[list[str]] = []
        self._in_h2 = False
        self._section: str | None = None
        self._in_findings = False
        self._row: list[str] | None = None
        self._cell: list[str] | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        self.tags.append((tag, a))
        if tag == "h2":
            self._in_h2 = True
            self.h2.append("")
        elif tag == "section":
            self._section = a.get("id")
            self.sections[str(self._section)] = ""
        elif tag == "table" and a.get("class") == "findings":
            self._in_findings = True
        elif tag == "tr" and self._in_findings:
            self._row = []
        elif tag == "td" and self._row is not None:
            self._cell = []

    def handle_endtag(self, tag: str) -> None:
        if tag == "h2":
            self._in_h2 = False
        elif tag == "section":
            self._section = None
        elif tag == "table":
            self._in_findings = False
        elif tag == "td" and self._row is not None and self._cell is not None:
            self._row.append("".join(self._cell))
            self._cell = None
        elif tag == "tr" and self._row is not None:
            if self._row:
                self.findings.append(self._row)
            self._row = None

    def handle_data(self, data: str) -> None:
        if self._in_h2:
            self.h2[-1] += data
        if self._section is not None:
            self.sections[self._section] += data
        if self._cell is not None:
            self._cell.append(data)


def parse(path: Path) -> tuple[str, _Doc]:
    text = path.read_text(encoding="utf-8")
    doc = _Doc()
    doc.feed(text)
    doc.close()
    return text, doc


def verdict(rows: list[list[str]], start: str) -> str:
    (row,) = [r for r in rows if r[0].startswith(start)]
    return row[-1]


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, _Doc]:
    out = build_report(make_inputs(), tmp_path_factory.mktemp("report") / "report.html")
    assert out.name == "report.html" and out.is_file()
    return parse(out)


def test_report_is_self_contained(report: tuple[str, _Doc]) -> None:
    text, doc = report
    for forbidden in ("http://", "https://", 'src="file', "<script", "<link", "@import", "url("):
        assert forbidden not in text
    tags = {t for t, _ in doc.tags}
    assert not tags & {"script", "link", "iframe", "object", "embed"}
    images = [a for t, a in doc.tags if t == "img"]
    # Fig. 6 (one path), Fig. 2 (one path), Fig. 7, Fig. 8.
    assert len(images) == 4
    for a in images:
        src = a["src"] or ""
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    hrefs = [a["href"] for t, a in doc.tags if "href" in a]
    assert hrefs and all((h or "").startswith("#") for h in hrefs)


def test_report_has_every_section(report: tuple[str, _Doc]) -> None:
    _, doc = report
    assert doc.h2 == [title for _, title in SECTIONS]
    assert "simulated" in doc.sections["study"]
    assert "42" in doc.sections["study"] and "0.1.0" in doc.sections["study"]


def test_findings_table_is_decided_from_the_numbers(report: tuple[str, _Doc]) -> None:
    _, doc = report
    rows = doc.findings
    assert len(rows) == 9
    assert verdict(rows, PATH_VS_NONE) == "reproduced"  # planted
    assert verdict(rows, PATH_VS_SIMPLE) == "reproduced"  # planted
    assert verdict(rows, FASTER) == "not reproduced"  # planted absent: simple is slower
    assert verdict(rows, CONVERGENCE) == "reproduced"  # 500 <= 1000 and 500 < 4000
    assert verdict(rows, SUCCESS) == "not reproduced"  # deep 50% < 68.9%
    assert verdict(rows, CURVATURE) == "reproduced"  # 1.4 > 0.6 > 0.2
    assert verdict(rows, PREDICTION) == "reproduced"  # about 0.8 mm
    assert {r[-1] for r in rows} <= {"reproduced", "not reproduced", "not testable"}


def test_prediction_error_and_nan_counts(report: tuple[str, _Doc]) -> None:
    _, doc = report
    for key in ("prediction_error_hand_mm", "prediction_error_mm"):  # both frames shown
        pe = np.array([r[key] for r in make_trials() if r["task"] == 1])
        expected = f"{pe.mean():.3g} ± {pe.std(ddof=1):.3g} mm (n = {pe.size})"
        assert expected in doc.sections["prediction"]
    assert "in the hand frame, before motion scaling" in doc.sections["prediction"]
    # Two auto trials of task 1 have no completion time; the others all have one.
    assert "2 of 20" in doc.sections["statistics"]
    assert doc.sections["statistics"].count("0 of 20") == 5


def test_questionnaire_without_answers(report: tuple[str, _Doc]) -> None:
    _, doc = report
    assert "no questionnaire data" in doc.sections["questionnaire"]


def test_questionnaire_with_answers(tmp_path: Path) -> None:
    answers = [
        LikertAnswer("H1", "auto", 4, "performance", 5),
        LikertAnswer("H2", "auto", 4, "performance", 4),
        {"participant": "H1", "mode": "none", "after_trials": 4, "statement": "efficiency",
         "score": 2},
    ]  # fmt: skip
    inputs = make_inputs(paths={}, representative=None, questionnaire=answers)
    _, doc = parse(build_report(inputs, tmp_path))
    q = doc.sections["questionnaire"]
    assert "no questionnaire data" not in q
    assert "4.5 ± 0.707 (n = 2)" in q
    assert "I could follow the path" in q and "I could reach the target in one go" in q


def test_findings_follow_the_data() -> None:
    # Remove the task-2 path-error effect: "auto < none in both tasks" no longer holds.
    inputs = make_inputs(trials=make_trials(auto_shift_task2=0.0))
    rows = {f.finding: f for f in evaluate_findings(inputs.numbers())}
    (both,) = [f for k, f in rows.items() if k.startswith(PATH_VS_NONE)]
    assert both.verdict == "not reproduced"
    assert "task 2" in both.this_run
    # Reversed curvature ordering and slow deep IRL.
    lp = with_summary(make_inputs().paths[1], "sampled", "deep", convergence_episode=5000)
    lp = dataclasses.replace(lp, curvature=SmoothingComparison(0.2, 1.6, 1.4))
    found = {f.finding.split(" ")[0]: f.verdict for f in evaluate_findings(
        make_inputs(paths={1: lp}).numbers()
    )}  # fmt: skip
    assert found["Deep"] == "not reproduced"
    assert found["Convolution"] == "not reproduced"


def test_missing_data_is_not_testable(tmp_path: Path) -> None:
    inputs = make_inputs(trials=[], paths={}, representative=None)
    findings = evaluate_findings(inputs.numbers())
    assert [f.verdict for f in findings] == ["not testable"] * len(findings)
    text, doc = parse(build_report(inputs, tmp_path / "sub" / "r.html"))
    assert doc.h2 == [title for _, title in SECTIONS]
    assert "<img" not in text


def test_bad_representative_is_a_data_error(tmp_path: Path) -> None:
    good = make_inputs().representative
    assert good is not None
    rep = dataclasses.replace(good, alpha=good.alpha[:-1])
    with pytest.raises(CosurgError, match="alpha"):
        build_report(make_inputs(paths={}, representative=rep), tmp_path)


def test_likert_answer_accepts_valid() -> None:
    a = LikertAnswer("P1", "simple", 1, "efficiency", 1)
    assert (a.score, a.statement) == (1, "efficiency")
    assert LikertAnswer("P1", "auto", np.int64(3), "performance", np.int64(5)).score == 5


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("score", 0),
        ("score", 6),
        ("score", 3.0),
        ("score", True),
        ("statement", "comfort"),
        ("mode", "manual"),
        ("after_trials", 0),
        ("participant", ""),
    ],
)
def test_likert_answer_rejects(field: str, value: object) -> None:
    good: dict[str, Any] = {
        "participant": "P1",
        "mode": "auto",
        "after_trials": 2,
        "statement": "performance",
        "score": 4,
    }
    good[field] = value
    with pytest.raises(CosurgError, match=field):
        LikertAnswer(**good)


@pytest.mark.parametrize("name", ["learning_curves", "planned_path"])
def test_path_figures_return_figures(name: str) -> None:
    from matplotlib.figure import Figure

    from cosurg.study import figures

    lp = make_inputs().paths[1]
    assert isinstance(getattr(figures, name)(lp), Figure)


def test_trial_figures_return_figures() -> None:
    from matplotlib.figure import Figure

    from cosurg.study import figures

    inputs = make_inputs()
    assert inputs.representative is not None
    assert isinstance(figures.representative_trial(inputs.representative), Figure)
    assert isinstance(figures.metrics_by_mode(inputs.trials, {}), Figure)


def _write_sweep(d: Path, verdicts: dict[str, list[list[str]]], base_point: int | None) -> None:
    """A sweep folder as ``cosurg sweep`` writes it: per point, each study's verdicts."""
    import json

    from cosurg.study.sweep_output import aggregate, write_csv

    n_points = len(next(iter(verdicts.values())))
    records = [
        {"point": p, "verdicts": {f: v[p][k] for f, v in verdicts.items()}, "effects": {}}
        for p in range(n_points)
        for k in range(len(next(iter(verdicts.values()))[p]))
    ]
    d.mkdir()
    labels = [f"task.shared.horizon={h}" for h in (5, 10, 20)][:n_points]
    write_csv([r | {"label": labels[r["point"]]} for r in aggregate(records, list(verdicts))],
              d / "points.csv")  # fmt: skip
    manifest = {"kind": "sweep", "version": "0.1.0", "seed": 3, "studies": 5,
                "points": [{"label": s, "config": {}} for s in labels], "spec": "gaps.toml",
                "base_point": base_point}  # fmt: skip
    (d / "manifest.json").write_text(json.dumps(manifest))


def test_reproduce_section_from_a_sweep(tmp_path: Path) -> None:
    from cosurg.study.sweep_output import load_sweep

    r, n = "reproduced", "not reproduced"
    _write_sweep(
        tmp_path / "sw",
        {
            "path_error_auto_vs_none": [[r, r, n, n, n], [r] * 5, [r, r, r, r, n]],
            "faster_simple_than_auto": [[n] * 5, [n] * 5, [n] * 5],
        },
        base_point=1,
    )
    sw = load_sweep(tmp_path / "sw")
    assert (sw.studies, sw.seed, sw.base_point, sw.spec) == (5, 3, 1, "gaps.toml")
    row = sw.fraction(2, "path_error_auto_vs_none")
    assert row is not None and (row["reproduced"], row["studies"]) == (4, 5)
    _, doc = parse(build_report(make_inputs(sweep=sw), tmp_path / "r.html"))
    sec = doc.sections["reproduce"]
    assert "5 simulated studies each, seed 3" in sec and "the base reading is point 1" in sec
    # 5/5 and 4/5 are >= 80 %: robust at the base (horizon 10) and at horizon 20, not at 5
    assert "5/5 studies at the base reading, robust at every reading but " in sec
    assert "robust at every reading but task.shared.horizon=5 (2/5)." in sec
    assert "0/5 studies at the base reading, reproduced at no reading" in sec
    assert "2/5 [" in sec and "4/5 [" in sec and "1: task.shared.horizon=10 (base)" in sec


def test_reproduce_section_without_a_sweep(report: tuple[str, _Doc]) -> None:
    _, doc = report
    assert "No sweep was given" in doc.sections["reproduce"]


def test_bad_sweep_folder_is_a_data_error(tmp_path: Path) -> None:
    from cosurg.cli import main
    from cosurg.errors import DataError
    from cosurg.study.sweep_output import load_sweep

    with pytest.raises(DataError, match="manifest.json: not found"):
        load_sweep(tmp_path)
    _write_sweep(tmp_path / "sw", {"path_error_auto_vs_none": [["reproduced"]]}, None)
    p = tmp_path / "sw" / "points.csv"
    p.write_text(p.read_text().replace(",1,1,", ",1,x,", 1))
    with pytest.raises(DataError, match=r"points.csv, line 2"):
        load_sweep(tmp_path / "sw")
    # cosurg study checks the folder before any work: one line, exit 2, no study folder
    assert main(["study", "--out", str(tmp_path / "o"), "--sweep", str(tmp_path / "none")]) == 2
    assert not (tmp_path / "o" / "study.db").exists()
