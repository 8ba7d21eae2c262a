"""Export a study database as CSV or Parquet tables (``cosurg export``)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cosurg.errors import CosurgError, StoreError
from cosurg.study.store import StudyStore

__all__ = ["export"]


def _flat_columns(name: str, a: NDArray[Any]) -> tuple[list[str], NDArray[Any]]:
    """Column names and a (T, C) view of a per-tick array (xyz for a last axis of 3)."""
    flat = a.reshape(a.shape[0], -1)
    if a.ndim == 1:
        return [name], flat
    inner = a.shape[1:]
    xyz = inner[-1] == 3
    names = []
    for idx in np.ndindex(*inner):
        parts = [str(i + 1) for i in idx[:-1]] + ["xyz"[idx[-1]] if xyz else str(idx[-1] + 1)]
        names.append(f"{name}_{'_'.join(parts)}")
    return names, flat


def export(db_path: str | Path, fmt: str = "csv", out_dir: str | Path | None = None) -> list[Path]:
    """Write a study's participants, trials and per-tick samples as CSV or Parquet.

    Files: ``participants.<ext>``, ``trials.<ext>`` (one row per trial),
    ``questionnaire.<ext>`` (the answers of real participants; empty otherwise) and
    ``samples.<ext>`` (one row per tick: ``trial_id``, ``tick``, then one column per
    scalar, e.g. ``measured_x`` or ``predicted_3_z`` for step 3 of the prediction).
    CSV floats are written with 17 significant digits (they round-trip exactly).

    Args:
        db_path: a study database.
        fmt: "csv" or "parquet" (needs the ``parquet`` extra, pyarrow).
        out_dir: output directory; default: next to the database.

    Returns:
        The written files.

    Raises:
        StoreError: the database is not a readable study.
        CosurgError: unknown format, or pyarrow missing for parquet.
    """
    if fmt not in ("csv", "parquet"):
        raise CosurgError(f"export format: expected 'csv' or 'parquet', got {fmt!r}")
    pa: Any = None
    pq: Any = None
    if fmt == "parquet":
        try:
            import pyarrow
            import pyarrow.parquet

            pa, pq = pyarrow, pyarrow.parquet
        except ImportError:
            raise CosurgError(
                "export --format parquet needs pyarrow: pip install 'cosurg[parquet]'"
            ) from None
    db = Path(db_path)
    out = Path(out_dir) if out_dir is not None else db.parent
    out.mkdir(parents=True, exist_ok=True)
    with StudyStore.open(db) as store:
        participants = [
            {"id": p["id"], "idx": p["idx"], **p["params"]} for p in store.participants()
        ]
        trials = store.trials()
        written = [
            _write_table(out / f"participants.{fmt}", participants, fmt, pa, pq),
            _write_table(out / f"trials.{fmt}", trials, fmt, pa, pq),
            _write_table(
                out / f"questionnaire.{fmt}",
                [dataclasses.asdict(a) for a in store.answers()],
                fmt,
                pa,
                pq,
            ),
        ]
        written.append(_write_samples(out / f"samples.{fmt}", store, trials, fmt, pa, pq))
    return written


def _write_table(path: Path, rows: list[dict[str, Any]], fmt: str, pa: Any, pq: Any) -> Path:
    if fmt == "parquet":
        pq.write_table(pa.Table.from_pylist(rows), path)
        return path
    import csv

    with path.open("w", newline="") as f:
        if rows:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows({k: ("" if v is None else v) for k, v in r.items()} for r in rows)
    return path


def _write_samples(
    path: Path, store: StudyStore, trials: list[dict[str, Any]], fmt: str, pa: Any, pq: Any
) -> Path:
    header: list[str] | None = None
    writer: Any = None
    with path.open("w" if fmt == "csv" else "wb") as f:
        for tr in trials:
            rec = store.samples(tr["id"])
            if not rec:
                continue
            n = next(iter(rec.values())).shape[0]
            names = ["trial_id", "tick"]
            cols: list[NDArray[Any]] = [np.full((n, 1), tr["id"]), np.arange(n)[:, None]]
            for field in sorted(rec):
                cn, flat = _flat_columns(field, rec[field])
                names += cn
                cols.append(flat)
            if header is None:
                header = names
                if fmt == "csv":
                    f.write(",".join(names) + "\n")
            elif names != header:
                raise StoreError(f"{store.path}: trial {tr['id']} has different sample fields")
            if fmt == "csv":
                block = np.hstack([c.astype(np.float64) for c in cols])
                fmts = ["%d", "%d"] + [
                    "%d" if np.issubdtype(c.dtype, np.integer) else "%.17g"
                    for c in cols[2:]
                    for _ in range(c.shape[1])
                ]
                np.savetxt(f, block, delimiter=",", fmt=fmts)
            else:
                arrays = [pa.array(c[:, j]) for c in cols for j in range(c.shape[1])]
                table = pa.Table.from_arrays(arrays, names=names)
                if writer is None:
                    writer = pq.ParquetWriter(f, table.schema)
                writer.write_table(table)
        if fmt == "parquet":
            if writer is None:  # no finished trial: an empty table with the key columns
                empty = pa.table(
                    {"trial_id": pa.array([], pa.int64()), "tick": pa.array([], pa.int64())}
                )
                pq.write_table(empty, f)
            else:
                writer.close()
    return path
