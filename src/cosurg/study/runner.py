"""Run a whole study: learn the paths, run every trial, record, then write the report.

``run_study(config, out_dir)`` writes ``OUT/study.db`` (:mod:`cosurg.study.store`),
``OUT/cache/`` (the learned paths, :mod:`cosurg.study.paths`) and ``OUT/report.html``
(:mod:`cosurg.study.report`).

1. **Checks first.** The folder is locked (:class:`~cosurg.study.lock.FolderLock`: a
   second process on the same folder stops at once, naming the holder's pid), and an
   existing database is opened, checked (schema, configuration, package version,
   design) and closed, all before any IRL runs.
2. **Workers.** One pool of worker processes serves the IRL runs and the trials. It is
   started with the ``spawn`` context, before the study database is opened, so no
   SQLite connection crosses a ``fork()``. Each worker asks the kernel for SIGKILL
   when its parent dies (``prctl(PR_SET_PDEATHSIG)`` on Linux) and also watches its
   parent's pid, and ignores SIGINT (the parent handles Ctrl-C). When the parent
   stops on an exception (Ctrl-C, SIGTERM turned into one by the CLI, an error), the
   pending work is cancelled and the workers are terminated
   (:func:`cosurg.study.executor.stop_pool`, which also keeps the exit from hanging).
3. **Paths.** :func:`cosurg.study.paths.learn_paths`, from the cache where it can.
4. **Trials.** The design (:func:`cosurg.study.protocol.design`) is inserted into the
   database as pending trials. Trials run in the workers; the main process commits
   their records one by one **in design order**, each in one transaction. Every
   trial's result is a function of its own seed and inputs only, so neither the number
   of workers nor where a resumed run restarts changes any stored number. Metrics:
   :func:`cosurg.study.outcome.trial_outcome`.
5. **Resume.** With ``resume=True`` the pending trials of the existing database run,
   with the paths stored in it (not the cache), so a resumed study cannot drift even
   if the cache was deleted.
6. **Report.** :meth:`cosurg.study.report.ReportInputs.from_store` and
   :func:`~cosurg.study.report.build_report`, when every trial is done.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Future
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cosurg import __version__
from cosurg.errors import ConfigError, StoreError
from cosurg.study.executor import LocalExecutor
from cosurg.study.lock import FolderLock
from cosurg.study.outcome import trial_outcome
from cosurg.study.paths import LearnedPath, learn_paths, missing_paths
from cosurg.study.protocol import MODES, StudyConfig, TrialPlan, design
from cosurg.study.store import DESIGN_COLUMNS, StudyStore

if TYPE_CHECKING:
    from cosurg.study.sweep_output import SweepResult

__all__ = [
    "DB_NAME",
    "OPTIONAL_SAMPLE_FIELDS",
    "REPORT_NAME",
    "SAMPLE_FIELDS",
    "StudyResult",
    "StudyTerminated",
    "run_study",
]

FloatArray = NDArray[np.float64]

# The per-tick fields of a TrialRecord that are stored (all of them).
SAMPLE_FIELDS: tuple[str, ...] = (
    "t", "hand", "predicted", "predicted_hand", "u_a", "alpha", "rule", "commanded", "measured",
    "q", "ik_clamped", "held",
)  # fmt: skip
OPTIONAL_SAMPLE_FIELDS: tuple[str, ...] = ()
"""Fields stored only where a record has them (none: ``held`` is in every record now)."""
DB_NAME = "study.db"
REPORT_NAME = "report.html"


@dataclass(frozen=True)
class StudyResult:
    """What :func:`run_study` produced.

    Attributes:
        db_path: the study database.
        report_path: ``report.html``, or None if no report was written.
        n_trials: trials in the design.
        n_run: trials run by this call (less than n_trials on a resume).
        wall_s: wall time of this call [s] (on a resume, of the resumed part only).
    """

    db_path: Path
    report_path: Path | None
    n_trials: int
    n_run: int
    wall_s: float


class StudyTerminated(KeyboardInterrupt):
    """SIGTERM arrived during :func:`run_study`; handled like Ctrl-C (a KeyboardInterrupt)."""


@contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """Turn SIGTERM into :class:`StudyTerminated` (main thread only) for the block."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: object) -> None:
        raise StudyTerminated(
            "terminated (SIGTERM); the finished trials are kept, --resume continues"
        )

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


# --------------------------------------------------------------------------- workers
def _run_one(
    plan: TrialPlan,
    task_config: Any,
    path: Mapping[str, FloatArray],
    params: Mapping[str, Any],
    ldlj_lowpass_hz: float | None,
) -> tuple[int, dict[str, NDArray[Any]], dict[str, Any]]:
    """One trial, in a worker: its id, per-tick samples and outcome.

    The operator is shown, and the metrics measure against, ``task_config.reference``'s
    path (:meth:`~cosurg.task.config.TaskConfig.shown_path`).
    """
    from cosurg.operators import ParticipantParams, SimulatedParticipant
    from cosurg.task.trajectory_follow import TrialSpec, run_trial

    device = SimulatedParticipant(ParticipantParams(**params))
    shown = task_config.shown_path(path["reference_mm"], path["planned_mm"])
    spec = TrialSpec(
        reference_mm=shown,
        planned_mm=path["planned_mm"],
        mode=plan.mode,
        disturbance=plan.disturbance,
        seed=plan.seed,
    )
    try:
        record = run_trial(spec, device, task_config)
    finally:
        device.close()
    samples = {name: np.asarray(getattr(record, name)) for name in SAMPLE_FIELDS}
    outcome = trial_outcome(record, shown, task_config, ldlj_lowpass_hz=ldlj_lowpass_hz)
    return plan.id, samples, outcome


class _Pool(LocalExecutor):
    """:class:`~cosurg.study.executor.LocalExecutor` (its pool, and its stop on an
    exception: nothing keeps running after Ctrl-C or SIGTERM) with the study's two
    ways to submit: one call (the IRL runs) and calls in order (the trials)."""

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future[Any]:
        if self._ex is not None:
            return self._ex.submit(fn, *args)
        fut: Future[Any] = Future()
        fut.set_result(fn(*args))
        return fut

    def ordered(self, fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]]) -> Iterator[Any]:
        """``fn(*args)`` of every call, in order, with at most 2 x workers in flight."""
        if self._ex is None:
            for args in calls:
                yield fn(*args)
            return
        window: deque[Future[Any]] = deque()
        todo = iter(calls)
        for args in todo:
            window.append(self._ex.submit(fn, *args))
            if len(window) >= 2 * self.workers:
                break
        while window:
            yield window.popleft().result()
            nxt = next(todo, None)
            if nxt is not None:
                window.append(self._ex.submit(fn, *nxt))


# --------------------------------------------------------------------------- checks
def _config_diff(stored: dict[str, Any], wanted: dict[str, Any], prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(stored) | set(wanted)):
        a, b = stored.get(k), wanted.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _config_diff(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k}: stored {a!r}, requested {b!r}")
    return out


def _design_rows(plans: Sequence[TrialPlan]) -> list[tuple[Any, ...]]:
    return [tuple(asdict(p)[c] for c in DESIGN_COLUMNS) for p in plans]


def _check_existing(db_path: Path, wanted: dict[str, Any], plans: Sequence[TrialPlan]) -> None:
    """Open, check and close an existing study database (before any expensive work).

    Raises:
        StoreError: not a study of this schema, or its trials are not the design.
        ConfigError: its configuration or package version differs.
    """
    with StudyStore.open(db_path) as store:
        stored = store.study()
        # a database from before StudyConfig.modes ran the paper's three modes
        stored_config = {"modes": list(MODES), "mode_sha256": {}, **stored["config"]}
        diff = _config_diff(stored_config, wanted)
        if stored["package_version"] != __version__:
            diff.append(
                f"package version: stored {stored['package_version']}, running {__version__}"
            )
        if diff:
            raise ConfigError(
                f"{db_path}: cannot resume, the configuration differs: " + "; ".join(diff)
            )
        rows = [tuple(r[c] for c in DESIGN_COLUMNS) for r in store.trials()]
        if rows != _design_rows(plans):
            raise StoreError(f"{db_path}: the stored trials do not match the study design")


# --------------------------------------------------------------------------- the study
def run_study(
    config: StudyConfig,
    out_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
    *,
    workers: int = 2,
    report: bool = True,
    sweep: str | Path | None = None,
) -> StudyResult:
    """Run (or resume) a study and write its database and report.

    Args:
        config: the study configuration.
        out_dir: output directory (created); holds ``study.db``, ``cache/``, ``report.html``.
        resume: continue the study in ``out_dir`` from its next unfinished trial. With no
            database there yet, a new study starts.
        progress: show tqdm progress bars on stderr.
        workers: worker processes for the IRL runs and the trials (1: in-process). It
            does not change any result.
        report: write ``report.html`` at the end.
        sweep: a finished ``cosurg sweep`` folder, shown in the report's section "What it
            takes to reproduce the paper" (read and checked before any work).

    Returns:
        The paths written and what was run.

    Raises:
        StoreError: another process holds ``out_dir``; ``out_dir`` already holds a
            study and ``resume`` is False; or the database there is not a readable
            study of this schema.
        ConfigError: ``workers`` < 1, or on resume, the stored configuration differs.
        DataError: a learned deep policy does not reach its target, or ``sweep`` is not
            a finished sweep.
        KeyboardInterrupt: Ctrl-C, or :class:`StudyTerminated` on SIGTERM; the trials
            committed so far stay, the workers are stopped.
    """
    from tqdm import tqdm

    from cosurg.operators import sample_participants

    t0 = time.perf_counter()
    if int(workers) < 1:
        raise ConfigError(f"workers: {workers}; expected >= 1")
    workers = int(workers)
    out = Path(out_dir)
    db_path = out / DB_NAME
    wanted = json.loads(json.dumps(config.to_dict()))
    plans = design(config)
    swept = None
    if sweep is not None:
        from cosurg.study.sweep_output import load_sweep

        swept = load_sweep(sweep)
    with _sigterm_as_interrupt(), FolderLock(out):
        exists = db_path.exists()
        if exists and not resume:
            raise StoreError(
                f"{db_path}: a study already exists here; pass --resume to continue it, "
                "or choose another --out"
            )
        if exists:
            _check_existing(db_path, wanted, plans)
        with _Pool(workers) as pool:  # before the database is opened: nothing to inherit
            learned: dict[int, LearnedPath] = {}
            if not exists or report:
                n_irl = 4 * len(missing_paths(config, out / "cache"))
                bar = tqdm(
                    total=n_irl, desc="IRL runs", unit="run", file=sys.stderr,
                    disable=not progress or not n_irl,
                )  # fmt: skip
                with bar:
                    submit = pool.submit if workers > 1 else None
                    learned = learn_paths(config, out / "cache", submit, lambda: bar.update(1))
            if exists:
                store = StudyStore.open(db_path)
            else:
                store = _create(db_path, config, wanted, plans, learned, sample_participants)
            with store:
                pending = [plans[row["id"] - 1] for row in store.trials(status="pending")]
                stored_paths = store.paths()
                params = {p["id"]: p["params"] for p in store.participants()}
                calls = [
                    (
                        replace(plan, mode=config.arbitration_mode(plan.mode)),  # label -> FILE
                        config.task_config,
                        stored_paths[plan.path],
                        params[plan.participant],
                        config.ldlj_lowpass_hz,
                    )
                    for plan in pending
                ]
                bar = tqdm(
                    total=len(plans), initial=len(plans) - len(pending), desc="trials",
                    unit="trial", file=sys.stderr, disable=not progress,
                )  # fmt: skip
                with bar:
                    for trial_id, samples, outcome in pool.ordered(_run_one, calls):
                        store.commit_trial(trial_id, samples, outcome)
                        bar.update(1)
                wall_s = time.perf_counter() - t0
                store.finish(wall_s)
                report_path = None
                if report:
                    report_path = _write_report(store, config, learned, out, wall_s, swept)
    return StudyResult(db_path, report_path, len(plans), len(pending), time.perf_counter() - t0)


def _create(
    db_path: Path,
    config: StudyConfig,
    wanted: dict[str, Any],
    plans: Sequence[TrialPlan],
    learned: Mapping[int, LearnedPath],
    sample_participants: Callable[[int, int], Sequence[Any]],
) -> StudyStore:
    participants = sample_participants(config.participants, config.seed)
    return StudyStore.create(
        db_path,
        wanted,
        config.seed,
        [(p.name, asdict(p)) for p in participants],
        [asdict(plan) for plan in plans],
        {
            i: {
                "cache_key": lp.cache_key,
                "reference_mm": lp.reference_mm,
                "planned_mm": lp.planned_mm,
                "raw_mm": lp.raw_mm,
            }
            for i, lp in learned.items()
        },
    )


def _write_report(
    store: StudyStore,
    config: StudyConfig,
    learned: Mapping[int, LearnedPath],
    out: Path,
    wall_s: float,
    sweep: SweepResult | None,
) -> Path:
    """``report.html`` of a finished study."""
    from cosurg.study.report import ReportInputs, build_report

    inputs = ReportInputs.from_store(store, config, learned, wall_s, sweep)
    return build_report(inputs, out / REPORT_NAME)
