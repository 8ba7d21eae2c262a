"""The outputs of a sweep or a power analysis: per-study tables, per-point aggregates
(Wilson CI of the fraction of studies reproducing each finding, t CI of the effect
size), and a self-contained HTML page with a plot per axis."""

from __future__ import annotations

import html
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cosurg import __version__
from cosurg.errors import DataError
from cosurg.study.findings import FINDINGS
from cosurg.study.html import Cell, page, para, png_uri, table
from cosurg.study.sweep_spec import Axis, SweepSpec, fmt_value

__all__ = [
    "ROBUST",
    "SweepResult",
    "aggregate",
    "load_sweep",
    "reproduce_section",
    "png",
    "study_table",
    "sweep_html",
    "wilson",
    "write_atomic",
    "write_csv",
    "write_table",
]


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` through a synced temporary file and a rename:
    a killed run leaves the old file or the new one, never half of one."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with tmp.open("w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)  # a killed run leaves no half-written study


# ------------------------------------------------------------------ aggregation
def wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a proportion k / n (95 % by default); (nan, nan) for n = 0."""
    if n == 0:
        return math.nan, math.nan
    p = k / n
    d = 1.0 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (0.0 if k == 0 else max(0.0, c - h)), (1.0 if k == n else min(1.0, c + h))


def _t_ci(x: np.ndarray) -> tuple[float, float, float]:
    """Mean and 95 % t interval of the finite values (NaNs where undefined)."""
    from scipy import stats as ss

    x = x[np.isfinite(x)]
    if x.size == 0:
        return math.nan, math.nan, math.nan
    m = float(np.mean(x))
    if x.size < 2:
        return m, math.nan, math.nan
    h = float(ss.t.ppf(0.975, x.size - 1) * np.std(x, ddof=1) / math.sqrt(x.size))
    return m, m - h, m + h


def aggregate(
    records: Sequence[Mapping[str, Any]], findings: Sequence[str]
) -> list[dict[str, Any]]:
    """Per point and finding: studies, reproduced, not testable, fraction with Wilson CI,
    mean effect with its 95 % t CI."""
    by_point: dict[int, list[Mapping[str, Any]]] = {}
    for r in records:
        by_point.setdefault(int(r["point"]), []).append(r)
    out = []
    for point, recs in sorted(by_point.items()):
        for name in findings:
            verdicts = [r["verdicts"].get(name) for r in recs]
            k = sum(v == "reproduced" for v in verdicts)
            lo, hi = wilson(k, len(recs))
            effects = np.asarray([r["effects"].get(name, math.nan) for r in recs], np.float64)
            m, elo, ehi = _t_ci(effects)
            out.append(
                {
                    "point": point,
                    "finding": name,
                    "studies": len(recs),
                    "reproduced": k,
                    "not_testable": sum(v == "not testable" for v in verdicts),
                    "fraction": k / len(recs),
                    "fraction_lo": lo,
                    "fraction_hi": hi,
                    "effect": m,
                    "effect_lo": elo,
                    "effect_hi": ehi,
                }
            )
    return out


def study_table(
    records: Sequence[Mapping[str, Any]], columns: Mapping[int, Mapping[str, Any]]
) -> list[dict[str, Any]]:
    """One flat row per study: point, study, seed, the point's ``columns``, metrics,
    ``verdict.NAME`` and ``effect.NAME``."""
    rows = []
    for r in records:
        row: dict[str, Any] = {"point": r["point"], "study": r["study"], "seed": r["seed"]}
        row.update(columns.get(int(r["point"]), {}))
        row.update(r["metrics"])
        row.update({f"verdict.{k}": v for k, v in r["verdicts"].items()})
        row.update({f"effect.{k}": v for k, v in r["effects"].items()})
        row["wall_s"] = r["wall_s"]
        rows.append(row)
    return rows


def write_table(rows: Sequence[Mapping[str, Any]], stem: Path) -> Path:
    """``stem.parquet`` with pyarrow, else ``stem.csv``; the path written."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return write_csv(rows, stem.with_suffix(".csv"))
    path = stem.with_suffix(".parquet")
    tmp = path.with_name(f".{path.name}.tmp")
    pq.write_table(pa.Table.from_pylist([dict(r) for r in rows]), tmp)
    os.replace(tmp, path)
    return path


def write_csv(rows: Sequence[Mapping[str, Any]], path: Path) -> Path:
    import csv

    names = list(dict.fromkeys(k for r in rows for k in r))
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, names)
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)
    return path


# ------------------------------------------------------------------ HTML
def png(fig: Any) -> str:
    """A pyplot figure as an ``<img>`` (base64 PNG); the figure is closed."""
    import matplotlib.pyplot as plt

    uri = png_uri(fig, dpi=90, bbox_inches="tight")
    plt.close(fig)
    return f'<img alt="plot" src="{uri}">'


def _num(x: float, fmt: str = ".2f") -> str:
    return "n/a" if x is None or not math.isfinite(x) else format(x, fmt)


def _axis_plot(
    axis: Axis, agg: Mapping[tuple[int, str], Mapping[str, Any]], names: Sequence[str]
) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if axis.kind == "grid" and len(axis.shape) == 2:
        cols = 3
        rows = math.ceil(len(names) / cols)
        fig, axs = plt.subplots(rows, cols, figsize=(4 * cols, 3.2 * rows), squeeze=False)
        ylab, xlab = (
            [fmt_value(v) for v in dict.fromkeys(c[i] for c in axis.values)] for i in (0, 1)
        )
        for ax, name in zip(axs.flat, names, strict=False):
            z = np.asarray([agg[p, name]["fraction"] for p in axis.points]).reshape(axis.shape)
            im = ax.imshow(z, vmin=0, vmax=1, cmap="viridis", origin="lower", aspect="auto")
            ax.set_xticks(range(axis.shape[1]), xlab)
            ax.set_yticks(range(axis.shape[0]), ylab)
            ax.set_xlabel(axis.fields[1], fontsize=8)
            ax.set_ylabel(axis.fields[0], fontsize=8)
            ax.set_title(name, fontsize=9)
        for ax in list(axs.flat)[len(names) :]:
            ax.axis("off")
        fig.colorbar(im, ax=axs, shrink=0.6, label="fraction reproducing")
        return png(fig)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4))
    x = np.arange(len(axis.points))
    labels = [", ".join(fmt_value(v) for v in c) for c in axis.values]
    any_effect = False
    for c, name in enumerate(names):
        rs = [agg[p, name] for p in axis.points]
        f = np.asarray([r["fraction"] for r in rs])
        err = np.asarray(
            [[r["fraction"] - r["fraction_lo"], r["fraction_hi"] - r["fraction"]] for r in rs]
        ).T
        style = {"marker": "o", "capsize": 3, "label": name, "color": f"C{c % 10}"}
        a1.errorbar(x, f, yerr=np.clip(np.nan_to_num(err), 0, None), **style)
        e = np.asarray([r["effect"] for r in rs], np.float64)
        if np.isfinite(e).any():
            eerr = np.asarray(
                [[r["effect"] - r["effect_lo"], r["effect_hi"] - r["effect"]] for r in rs]
            ).T
            a2.errorbar(x, e, yerr=np.clip(np.nan_to_num(eerr), 0, None), **style)
            any_effect = True
    for ax, yl in (
        (a1, "fraction of studies reproducing (Wilson 95 % CI)"),
        (a2, "effect size (95 % CI)"),
    ):
        ax.set_xticks(x, labels, rotation=20, fontsize=8)
        ax.set_xlabel(" / ".join(axis.fields), fontsize=8)
        ax.set_ylabel(yl, fontsize=8)
        ax.grid(alpha=0.3)
    a1.set_ylim(-0.05, 1.05)
    a2.axhline(0, color="k", lw=0.5)
    a1.legend(fontsize=7, loc="best")
    if any_effect:
        a2.legend(fontsize=7, loc="best")
    return png(fig)


def sweep_html(
    spec: SweepSpec, agg_rows: Sequence[Mapping[str, Any]], names: Sequence[str], wall_s: float
) -> str:
    """The sweep's self-contained summary page."""
    agg = {(int(r["point"]), str(r["finding"])): r for r in agg_rows}
    doc = {f.name: f for f in FINDINGS}
    parts = [
        f"<p>Spec <code>{html.escape(str(spec.path))}</code>: {len(spec.points)} points, "
        f"{spec.studies} studies each, seed {spec.seed}, cosurg {__version__}; "
        f"{wall_s:.0f} s in this run. Each study draws new participants and runs the full "
        "protocol summary-only; its findings are decided as the report does. The IRL paths are "
        "learned once per point with the sweep seed, so the IRL and smoothing findings are the "
        "same in every study of a point. Fraction: studies reproducing the finding (Wilson "
        "95 % CI); effect: Cliff's delta in the paper's direction for comparisons of modes, "
        "(mean − 0.86)/0.35 for the prediction error, ε² for the Kruskal-Wallis finding "
        "(mean, 95 % t CI).</p>",
        "<h2>Findings</h2><ul>"
        + "".join(
            f"<li><b>{n}</b>: {html.escape(doc[n].finding)} (paper: "
            f"{html.escape(doc[n].paper)})</li>"
            for n in names
            if n in doc
        )  # fmt: skip
        + "</ul>",
    ]
    for axis in spec.axes:
        parts.append(
            f"<h2>Axis {html.escape(axis.name)}: {html.escape(', '.join(axis.fields))}</h2>"
        )
        parts.append(_axis_plot(axis, agg, names))
        head = "".join(f"<th>{html.escape(n)}</th>" for n in names)
        body = []
        for combo, p in zip(axis.values, axis.points, strict=True):
            cells = []
            for n in names:
                r = agg[p, n]
                cells.append(
                    f"<td class=n>{r['reproduced']}/{r['studies']} = {_num(r['fraction'])} "
                    f"[{_num(r['fraction_lo'])}, {_num(r['fraction_hi'])}]"
                    + (
                        f"<br>d {_num(r['effect'])} "
                        f"[{_num(r['effect_lo'])}, {_num(r['effect_hi'])}]"
                        if math.isfinite(r["effect"])
                        else ""
                    )  # fmt: skip
                    + "</td>"
                )
            label = html.escape(", ".join(fmt_value(v) for v in combo))
            body.append(f"<tr><td>{label} (point {p})</td>{''.join(cells)}</tr>")
        parts.append(f"<table><tr><th>value</th>{head}</tr>{''.join(body)}</table>")
    return page("cosurg sweep: what it takes to reproduce the paper", "".join(parts))


# ------------------------------------------------------------------ reading a sweep back
ROBUST = 0.8
"""A finding is reproduced *robustly* at a reading when at least this fraction of the
studies reproduce it (the conventional power of 0.8, as ``cosurg power`` uses)."""


@dataclass(frozen=True)
class SweepResult:
    """A finished sweep, read back from its folder for the study report.

    Attributes:
        path: the sweep's folder.
        spec: the spec's file name; version: cosurg's version that ran it.
        seed, studies: the sweep's seed and K studies per point.
        labels: point index -> its label (the fields it changes from the base).
        base_point: the index of the point that is the spec's base, or None.
        rows: ``points.csv``: per point and finding, ``studies``, ``reproduced``,
            ``fraction`` [0, 1] with ``fraction_lo``/``fraction_hi`` (Wilson 95 %).
    """

    path: Path
    spec: str
    version: str
    seed: int
    studies: int
    labels: Mapping[int, str]
    base_point: int | None
    rows: tuple[Mapping[str, Any], ...]

    def fraction(self, point: int, finding: str) -> Mapping[str, Any] | None:
        """The ``points.csv`` row of one point and finding, or None."""
        for r in self.rows:
            if r["point"] == point and r["finding"] == finding:
                return r
        return None


def load_sweep(path: str | os.PathLike[str]) -> SweepResult:
    """Read a finished sweep's ``manifest.json`` and ``points.csv``.

    Raises:
        DataError: the folder, a file or a column is missing or malformed (named).
    """
    import csv
    import json

    d = Path(path)
    mpath, ppath = d / "manifest.json", d / "points.csv"
    for need in (mpath, ppath):
        if not need.is_file():
            raise DataError(f"{need}: not found; expected a finished `cosurg sweep` folder")
    try:
        man = json.loads(mpath.read_text())
        labels = {i: str(p["label"]) for i, p in enumerate(man["points"])}
        seed, studies, version = int(man["seed"]), int(man["studies"]), str(man["version"])
        spec, base = str(man.get("spec", "")), man.get("base_point")
        if man.get("kind") != "sweep":
            raise ValueError(f"kind {man.get('kind')!r}, expected 'sweep'")
    except (ValueError, KeyError, TypeError) as exc:
        raise DataError(f"{mpath}: not a sweep manifest ({exc})") from exc
    rows = []
    try:
        with ppath.open(newline="") as f:
            for i, r in enumerate(csv.DictReader(f), start=2):
                where = f"{ppath}, line {i}"
                try:
                    point, k, n = int(r["point"]), int(r["reproduced"]), int(r["studies"])
                    lo, hi = float(r["fraction_lo"]), float(r["fraction_hi"])
                except (KeyError, TypeError, ValueError) as exc:
                    raise DataError(f"{where}: {exc}; expected point, finding, studies, "
                                    "reproduced, fraction_lo, fraction_hi") from exc  # fmt: skip
                if point not in labels or not 0 <= k <= n or n < 1:
                    raise DataError(
                        f"{where}: point {point}, {k} of {n} studies; not in the manifest"
                    )
                rows.append({"point": point, "finding": str(r["finding"]), "studies": n,
                             "reproduced": k, "fraction": k / n, "fraction_lo": lo,
                             "fraction_hi": hi})  # fmt: skip
    except UnicodeDecodeError as exc:
        raise DataError(f"{ppath}: not UTF-8 text ({exc})") from exc
    if not rows:
        raise DataError(f"{ppath}: no rows; expected one per point and finding")
    return SweepResult(d, spec, version, seed, studies, labels,
                       None if base is None else int(base), tuple(rows))  # fmt: skip


def reproduce_section(sw: SweepResult | None, version: str | None = None) -> list[str]:
    """The HTML of the report's section "What it takes to reproduce the paper": which
    readings of what the paper leaves open reproduce which findings, from a sweep
    (``version``: the study's cosurg version, compared with the sweep's)."""
    if sw is None:
        return [
            para(
                "No sweep was given for this report. `cosurg sweep sweeps/paper_gaps.toml "
                "--out DIR` runs K simulated studies at each reading the paper leaves open "
                "(reference path, direction error, horizon, control period, operator noise, "
                "the alphas of simple and auto); `cosurg study --sweep DIR` then shows here "
                "which readings reproduce which findings, and how robustly."
            )
        ]
    names = list(dict.fromkeys(str(r["finding"]) for r in sw.rows))
    spec = {f.name: f for f in FINDINGS}
    other = "" if version in (None, sw.version) else f" (this study: {version})"
    base = "" if sw.base_point is None else f"; the base reading is point {sw.base_point}"
    out = [
        para(
            f"From the sweep in {sw.path} ({sw.spec or 'spec'}: {len(sw.labels)} readings, "
            f"{sw.studies} simulated studies each, seed {sw.seed}, cosurg {sw.version}{other}"
            f"{base}). Each study draws new participants and runs the whole protocol; its "
            "findings are decided as in the table above. A cell is the number of studies "
            "that reproduce the finding, with the Wilson 95 % CI of the fraction; "
            f"robust: at least {ROBUST:.0%} of the studies. No default of cosurg was "
            "changed to make a finding appear."
        )
    ]
    items = []
    for n in names:
        rows = {p: r for p in sw.labels if (r := sw.fraction(p, n)) is not None}

        def at(points: list[int], rows: Mapping[int, Mapping[str, Any]] = rows) -> str:
            return "; ".join(
                f"{sw.labels[p]} ({rows[p]['reproduced']}/{rows[p]['studies']})" for p in points
            )

        robust = [p for p, r in rows.items() if r["fraction"] >= ROBUST]
        weak = [p for p, r in rows.items() if r["fraction"] < ROBUST]
        some = [p for p in weak if rows[p]["reproduced"]]
        at_base = rows.get(sw.base_point) if sw.base_point is not None else None
        said = [] if at_base is None else [
            f"{at_base['reproduced']}/{at_base['studies']} studies at the base reading"
        ]  # fmt: skip
        if robust and not weak:
            said.append("robust at every reading")
        elif len(robust) > len(weak):
            said.append("robust at every reading but " + at(weak))
        elif robust:
            said.append("robust only at " + at(robust))
        elif some:
            said.append("never robust; sometimes at " + at(some))
        else:
            said.append("reproduced at no reading")
        text = spec[n].finding if n in spec else n
        items.append(
            f"<li><b>{html.escape(n)}</b> ({html.escape(text)}): "
            f"{html.escape(', '.join(said))}.</li>"
        )
    out.append("<ul>" + "".join(items) + "</ul>")
    body = []
    for p, label in sw.labels.items():
        cells: list[str | Cell] = [f"{p}: {label}" + (" (base)" if p == sw.base_point else "")]
        for n in names:
            r = sw.fraction(p, n)
            if r is None:
                cells.append("")
                continue
            robust_here = r["fraction"] >= ROBUST
            cls = "reproduced" if robust_here else "not-reproduced" if not r["reproduced"] else ""
            ci = f"[{r['fraction_lo']:.2f}, {r['fraction_hi']:.2f}]"
            cells.append(Cell(f"{r['reproduced']}/{r['studies']} {ci}", cls))
        body.append(cells)
    out.append(table(("reading", *names), body, "reproduce"))
    return out
