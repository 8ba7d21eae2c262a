"""``cosurg power``: how many participants a real study needs (issue 11 §3).

A Monte Carlo of whole simulated studies: for each number of participants N, K
studies each draw N new participants (study k of the i-th N has the seed of point i,
study k: :func:`cosurg.study.sweep.study_seed`), run the full protocol summary-only
and are analysed as the report does (Kruskal-Wallis + Dunn, Bonferroni;
:func:`cosurg.study.findings.evaluate_findings`). The power of a finding at N is the
fraction of studies that reproduce it, with its Wilson 95 % interval. For
``ldlj_no_effect_without_disturbance`` (a non-significant test) that fraction is the
probability of seeing no effect, not a power in the usual sense.

Outputs: ``OUT/power.csv`` (finding, participants, studies, reproduced, power,
power_lo, power_hi), ``OUT/power.html`` (a plot of power against N per finding) and
the per-study files of :func:`cosurg.study.sweep.run_studies` (``--resume``).
"""

from __future__ import annotations

import html
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cosurg.errors import ConfigError
from cosurg.study.findings import FINDINGS, FindingSpec
from cosurg.study.html import page
from cosurg.study.sweep import run_studies
from cosurg.study.sweep_output import aggregate, png, write_atomic, write_csv
from cosurg.study.sweep_spec import Point, Setup, set_field

__all__ = ["DEFAULT_FINDINGS", "POWER_TARGET", "PowerResult", "parse_range", "run_power"]

POWER_TARGET = 0.8
DEFAULT_FINDINGS: tuple[str, ...] = tuple(
    f.name for f in FINDINGS if f.comparison in ("dunn", "kruskal_not_significant", "within_sd")
)
"""The findings that depend on the participants (the IRL ones do not: paths are fixed)."""


def parse_range(text: str) -> tuple[int, ...]:
    """The participant counts N: ``"3..20"`` -> 3, 4, ..., 20; ``"4..20:4"`` -> 4, 8, ...,
    20 (a step); ``"5,10,20"``; ``"5"``. Sorted, each once.

    Raises:
        ConfigError: not of these forms with integers 1 <= A <= B and step >= 1
            (e.g. ``10..3``).
    """
    out: set[int] = set()
    for part in text.split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:\.\.\s*(\d+)\s*(?::\s*(\d+)\s*)?)?", part)
        if m is None:
            raise ConfigError(
                f"--participants: {text!r}; expected A..B, A..B:STEP, N,N,... or N (e.g. 3..20)"
            )
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) is not None else lo
        step = int(m.group(3)) if m.group(3) is not None else 1
        if lo < 1 or hi < lo or step < 1:
            raise ConfigError(
                f"--participants: {text!r}; expected A..B with 1 <= A <= B and a step >= 1"
            )
        out.update(range(lo, hi + 1, step))
    return tuple(sorted(out))


def _findings(names: Sequence[str] | None) -> tuple[FindingSpec, ...]:
    by_name = {f.name: f for f in FINDINGS}
    chosen = list(names) if names else list(DEFAULT_FINDINGS)
    bad = [n for n in chosen if n not in by_name]
    if bad:
        raise ConfigError(f"--finding: {bad[0]!r}; expected one of {', '.join(by_name)}")
    return tuple(by_name[n] for n in dict.fromkeys(chosen))


@dataclass(frozen=True)
class PowerResult:
    """What :func:`run_power` wrote and found.

    Attributes:
        rows: one per (finding, N): power and its Wilson CI (the rows of ``power.csv``).
        smallest_n: finding -> the smallest N with power >= 0.8, or None.
        csv_path, html_path: the files written.
    """

    rows: tuple[dict[str, Any], ...]
    smallest_n: dict[str, int | None]
    csv_path: Path
    html_path: Path


def _plot(rows: Sequence[dict[str, Any]], names: Sequence[str]) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4.5))
    for name in names:
        rs = [r for r in rows if r["finding"] == name]
        n = [r["participants"] for r in rs]
        ax.plot(n, [r["power"] for r in rs], marker="o", label=name)
        ax.fill_between(n, [r["power_lo"] for r in rs], [r["power_hi"] for r in rs], alpha=0.15)
    ax.axhline(POWER_TARGET, color="k", lw=0.8, ls="--")
    ax.set_xlabel("participants N")
    ax.set_ylabel("power (Wilson 95 % CI)")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return png(fig)


def run_power(
    participants: Sequence[int],
    studies: int,
    out: str | Path,
    *,
    seed: int = 0,
    findings: Sequence[str] | None = None,
    base: Setup | None = None,
    executor: str = "local",
    workers: int = 2,
    address: str | None = None,
    resume: bool = False,
    progress: bool = True,
) -> PowerResult:
    """Power against N for each finding; writes ``power.csv`` and ``power.html``.

    Args:
        participants: the values of N.
        studies: K studies per N (>= 1).
        out: the output folder.
        seed: the seed of every study (and of the IRL paths).
        findings: finding names (default :data:`DEFAULT_FINDINGS`).
        base: the configuration besides N (``--config SPEC.toml``'s ``[base]``).
        executor, workers, address, resume, progress: as :func:`~cosurg.study.sweep.run_studies`.

    Raises:
        ConfigError: bad N, K, finding name, executor or Ray address (before any work).
    """
    t0 = time.perf_counter()
    specs = _findings(findings)
    if isinstance(studies, bool) or not isinstance(studies, int) or studies < 1:
        raise ConfigError(f"--studies: {studies!r}; expected an integer >= 1")
    if not participants or any(int(n) < 1 for n in participants):
        raise ConfigError(f"--participants: {participants}; expected values >= 1")
    setup = base if base is not None else Setup()
    points = [
        Point(i, set_field(setup, "study.participants", int(n)), f"N={n}")
        for i, n in enumerate(participants)
    ]
    o = Path(out)
    o.mkdir(parents=True, exist_ok=True)
    records = run_studies(
        o, "power", points, studies, seed, executor=executor, workers=workers,
        address=address, resume=resume, progress=progress, findings=specs,
    )  # fmt: skip
    names = [f.name for f in specs]
    rows = tuple(
        {
            "finding": r["finding"],
            "participants": int(participants[r["point"]]),
            "studies": r["studies"],
            "reproduced": r["reproduced"],
            "not_testable": r["not_testable"],
            "power": r["fraction"],
            "power_lo": r["fraction_lo"],
            "power_hi": r["fraction_hi"],
        }
        for r in sorted(
            aggregate(records, names), key=lambda r: (names.index(r["finding"]), r["point"])
        )
    )
    smallest: dict[str, int | None] = {}
    for name in names:
        ok = [
            r["participants"] for r in rows if r["finding"] == name and r["power"] >= POWER_TARGET
        ]
        smallest[name] = min(ok) if ok else None
    csv_path = write_csv(rows, o / "power.csv")
    doc = {f.name: f for f in specs}
    span = f"none in {min(participants)}..{max(participants)}"
    table = "".join(
        f"<tr><td>{html.escape(n)}</td><td>{html.escape(doc[n].finding)}</td>"
        f"<td>{span if smallest[n] is None else smallest[n]}</td></tr>"
        for n in names
    )
    body = (
        f"<p>{studies} simulated studies per N, seed {seed}, {time.perf_counter() - t0:.0f} s in "
        "this run. Each study draws N new participants and runs the full protocol; power is the "
        "fraction of studies whose analysis (Kruskal-Wallis + Dunn, Bonferroni, as the report) "
        "reproduces the finding, with its Wilson 95 % CI. The paths are learned once (seed "
        f"{seed}).</p>" + _plot(rows, names) + "<h2>Smallest N with power &ge; "
        f"{POWER_TARGET:g}</h2><table><tr><th>finding</th><th>claim</th><th>N</th></tr>"
        f"{table}</table>"
    )
    html_path = o / "power.html"
    write_atomic(html_path, page("cosurg power: participants needed", body))
    return PowerResult(rows, smallest, csv_path, html_path)


def describe(result: PowerResult, participants: Sequence[int]) -> list[str]:
    """The lines ``cosurg power`` prints: the smallest N per finding."""
    span = f"{min(participants)}..{max(participants)}"
    return [
        f"{name}: smallest N with power >= {POWER_TARGET:g}: "
        + (str(n) if n is not None else f"none in {span}")
        for name, n in result.smallest_n.items()
    ] + [f"table: {result.csv_path.resolve()}", f"plot: {result.html_path.resolve()}"]
