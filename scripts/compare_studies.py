"""Compare two study folders (``cosurg study --out A`` and ``--out B``), e.g. before and
after a change that must keep every figure: per-trial metrics, the stored per-tick
samples, and the numbers of the two reports.

    python scripts/compare_studies.py A B

Prints what differs; exits 1 if any trial metric or common sample block differs. The
bundled path index is the ``trials`` column ``trial`` in schema 1 and ``path`` after.
Report numbers that differ are printed with their context (wall times and dates
always do).
"""

from __future__ import annotations

import difflib
import html
import re
import sqlite3
import sys
from pathlib import Path

METRICS = (
    "participant", "task", "mode", "order", "seed", "status", "success", "completion_time_s",
    "path_error_mm_s", "path_error_mm2", "ldlj", "sparc", "prediction_error_mm", "alpha_mean",
    "alpha_share_above_half", "rule_switches", "duration_s", "n_ticks", "disturbance_x_mm",
    "disturbance_y_mm", "disturbance_z_mm",
)  # fmt: skip


def trials(con: sqlite3.Connection) -> list[tuple[object, ...]]:
    cols = {r[1] for r in con.execute("pragma table_info(trials)")}
    path = "path" if "path" in cols else "trial"
    q = ", ".join(f'"{c}"' for c in METRICS)
    return con.execute(f'select id, "{path}", {q} from trials order by id').fetchall()


def samples(con: sqlite3.Connection) -> dict[tuple[int, str, int], bytes]:
    q = "select trial_id, field, batch, data from samples"
    return {(t, f, b): d for t, f, b, d in con.execute(q)}


def report_words(folder: Path) -> list[str]:
    t = (folder / "report.html").read_text(encoding="utf-8")
    t = re.sub(r"<style.*?</style>|<img[^>]*>", "", t, flags=re.S)
    return html.unescape(re.sub(r"<[^>]+>", " ", t)).split()


def main(a: Path, b: Path) -> int:
    ca, cb = (sqlite3.connect(f"file:{d / 'study.db'}?mode=ro", uri=True) for d in (a, b))
    ta, tb = trials(ca), trials(cb)
    bad = [(x, y) for x, y in zip(ta, tb, strict=False) if x != y]
    print(f"trials: {len(ta)} and {len(tb)} rows of {len(METRICS) + 2} columns; "
          f"{len(bad)} differ")  # fmt: skip
    for x, y in bad[:5]:
        print(f"  {x}\n  {y}")
    sa, sb = samples(ca), samples(cb)
    common = sa.keys() & sb.keys()
    fields = {k[1] for k in sa} ^ {k[1] for k in sb}
    same = sum(sa[k] == sb[k] for k in common)
    print(f"samples: {len(common)} common blocks, {same} byte-identical; fields in one "
          f"only: {sorted(fields) or 'none'}")  # fmt: skip
    wa, wb = report_words(a), report_words(b)
    ops = difflib.SequenceMatcher(a=wa, b=wb, autojunk=False).get_opcodes()
    diff = [op for op in ops if op[0] != "equal"]
    print(f"report: {len(wa)} and {len(wb)} words; {len(diff)} places differ")
    for _, i1, i2, j1, j2 in diff:
        before, after = " ".join(wa[max(i1 - 3, 0) : i2 + 1]), " ".join(wb[max(j1 - 3, 0) : j2 + 1])
        print(f"  {before!r}\n  -> {after!r}")
    return int(bool(bad) or len(ta) != len(tb) or same != len(common))


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    sys.exit(main(Path(sys.argv[1]), Path(sys.argv[2])))
