"""The paper's findings as named specs, decided from a study's numbers alone."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np

from cosurg.study.findings import FINDINGS, StudyNumbers, evaluate_findings


def numbers(deep_success: float, linear_success: float, pe_mm: list[float]) -> StudyNumbers:
    """Numbers of a two-path study without mode statistics."""
    irl = {
        ("sampled", "deep", "success_rate"): np.array([deep_success, deep_success]),
        ("sampled", "linear", "success_rate"): np.array([linear_success, linear_success]),
        ("sampled", "deep", "convergence_episode"): np.array([900.0, 1100.0]),
        ("sampled", "linear", "convergence_episode"): np.array([3000.0, 5000.0]),
    }
    curvature = {
        "conv_cubic": np.array([1.0, 1.2]),
        "cubic": np.array([0.5, 0.4]),
        "linear": np.array([0.1, 0.0]),
    }
    return StudyNumbers(irl, curvature, np.asarray(pe_mm, dtype=np.float64), {})


def verdicts(n: StudyNumbers, specs: tuple = FINDINGS) -> dict[str, str]:
    return {f.name: f.verdict for f in evaluate_findings(n, specs)}


def test_specs_are_named_and_carry_the_paper_numbers() -> None:
    names = [s.name for s in FINDINGS]
    assert len(names) == 9 == len(set(names))
    by = {s.name: s for s in FINDINGS}
    assert by["irl_convergence"].threshold == (1000.0,)
    assert by["irl_success_rate"].paper_value == (0.689, 0.739)
    assert by["lms_prediction_error"].paper_value == (0.86, 0.35)
    crit = {f.name: f.criterion for f in evaluate_findings(numbers(0.7, 0.8, [0.8]))}
    assert "deep >= 68.9% and linear >= 73.9%" in crit["irl_success_rate"]
    assert "[0.51, 1.21] mm" in crit["lms_prediction_error"]


def test_thresholds_decide_at_the_boundary() -> None:
    # The paper's rates themselves reproduce it; a hair below does not.
    assert verdicts(numbers(0.689, 0.739, [0.86]))["irl_success_rate"] == "reproduced"
    assert verdicts(numbers(0.6889, 0.739, [0.86]))["irl_success_rate"] == "not reproduced"
    # Mean 1000 episodes (900, 1100) is "within 1000"; the ordering 1.1 > 0.45 > 0.05 holds.
    v = verdicts(numbers(0.7, 0.8, [0.5, 0.6]))
    assert v["irl_convergence"] == "reproduced" and v["smoothing_curvature"] == "reproduced"
    # Prediction error band 0.86 ± 0.35 mm: mean 0.55 in, 0.5 is below 0.51.
    assert v["lms_prediction_error"] == "reproduced"
    assert verdicts(numbers(0.7, 0.8, [0.5]))["lms_prediction_error"] == "not reproduced"
    # No statistics: every comparison of modes is "not testable".
    assert {v[s.name] for s in FINDINGS if s.comparison == "dunn"} == {"not testable"}


def test_the_table_drives_the_verdict() -> None:
    """Changing one spec's threshold changes that finding only."""
    n = numbers(0.5, 0.9, [0.86])
    assert verdicts(n)["irl_success_rate"] == "not reproduced"
    lenient = tuple(
        dataclasses.replace(s, threshold=(0.5, 0.9)) if s.name == "irl_success_rate" else s
        for s in FINDINGS
    )
    a, b = verdicts(n), verdicts(n, lenient)
    assert b["irl_success_rate"] == "reproduced"
    assert {k: x for k, x in a.items() if k != "irl_success_rate"} == {
        k: x for k, x in b.items() if k != "irl_success_rate"
    }


def test_findings_import_no_matplotlib() -> None:
    code = (
        "import sys, cosurg.study.findings as f, numpy as np\n"
        "n = f.StudyNumbers({}, {}, np.zeros(0), {})\n"
        "assert [x.verdict for x in f.evaluate_findings(n)] == ['not testable'] * 9\n"
        "print('matplotlib' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
