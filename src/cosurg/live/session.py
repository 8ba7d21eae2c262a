"""A participant's session: the paper's protocol with a person (or a simulated one) live.

``run_session(SessionConfig(...))`` is ``cosurg live``:

1. **Study database.** ``OUT/study.db`` is a study database of
   :mod:`cosurg.study.store` (the schema and code path of ``cosurg study``): the
   participant is stored with kind ``'live'``; its design rows (the
   :func:`cosurg.study.protocol.design` of this participant's index, so the mode
   blocks follow the balanced Latin square) are inserted up front as pending; the
   learned paths come from :mod:`cosurg.study.paths` and its cache ``OUT/cache``.
   The participant's number is the one its id ends in (``P01`` -> index 0).
2. **Familiarisation** (``--protocol full``): practice trials on the first trial's
   path in mode ``none``, not recorded, repeated until the participant presses
   **Ready** (skipped with ``--autostart`` and on a resumed session).
3. **Trials** in the participant's order (24 for ``full``, one for ``single``); each
   starts with **Start** in the page or the device's start button (``--autostart``:
   as soon as the device streams valid samples), runs in real time
   (:func:`cosurg.live.loop.run_live_trial`), and is committed at its end in one
   transaction with its samples (incl. ``held``), outcome and ``live_stats``.
   Task 2 adds the 10 mm step disturbance at t = 3 s.
4. **E-stop** (page button, the device's e-stop bit, Ctrl-C): the tool holds (no
   further command), the trial is committed as ``'aborted'`` with what it recorded,
   and nothing else is lost. After a page or device e-stop the session waits for
   Start (the next trial); Ctrl-C ends the session (exit 130) and ``--resume`` later
   continues at the next pending trial. Aborted trials are not repeated.
5. **Questionnaire**: the paper's two 5-point Likert statements for every mode the
   participant did, answered in the page; stored with
   :meth:`~cosurg.study.store.StudyStore.add_answers` (``after_trials`` = the
   trials done). A session resumed after the answers were stored does not ask again.
"""

from __future__ import annotations

import gc
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from cosurg.errors import ConfigError, CosurgError, StoreError
from cosurg.live.config import DB_NAME, SessionConfig, SessionResult, participant_index
from cosurg.live.loop import LiveSlot, LiveTrialResult, run_live_trial

__all__ = ["SessionConfig", "SessionResult", "participant_index", "run_session"]

_SWITCH_INTERVAL_S = 2e-4  # GIL hand-over interval while a session runs (default 5 ms)
_RT_PRIORITY = 10  # SCHED_FIFO priority of the loop's thread, where the OS permits it


def _realtime(on: bool) -> str:
    """Ask for (or give back) real-time scheduling; the policy of this thread in force.

    The loop's thread gets SCHED_FIFO priority ``_RT_PRIORITY``, every other thread of
    the process (viewer, viser's server, device receivers) one below it: a thread that
    holds the GIL must not be starved by other processes while the loop waits for it.
    Without the permission (not root, no CAP_SYS_NICE) nothing changes.
    """
    me = threading.get_native_id()
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [me]
    for tid in tids:
        try:
            if on:
                prio = _RT_PRIORITY if tid == me else _RT_PRIORITY - 1
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(prio))
            else:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except (AttributeError, OSError):
            pass
    try:
        return "fifo" if os.sched_getscheduler(0) == os.SCHED_FIFO else "other"
    except (AttributeError, OSError):
        return "other"


# --------------------------------------------------------------------------- design
def _study_config(cfg: SessionConfig) -> Any:
    from cosurg.study.protocol import StudyConfig
    from cosurg.task.config import TaskConfig

    idx = participant_index(cfg.participant)
    task_config = TaskConfig(period_s=1.0 / cfg.rate_hz, backend=cfg.robot)
    if cfg.protocol == "single":
        return StudyConfig(
            participants=idx + 1,
            seed=cfg.seed,
            paths=(cfg.path,),
            tasks=(cfg.task,),
            task_config=task_config,
        )
    return StudyConfig(participants=idx + 1, seed=cfg.seed, task_config=task_config)


def _plans(cfg: SessionConfig, study: Any) -> list[Any]:
    from cosurg.study.protocol import design

    idx = participant_index(cfg.participant)
    plans = [p for p in design(study) if p.participant == f"P{idx + 1}"]
    if cfg.protocol == "single":
        plans = [replace(p, order=1) for p in plans if p.mode == cfg.mode]
    return [replace(p, participant=cfg.participant) for p in plans]


def _params(cfg: SessionConfig) -> dict[str, Any]:
    return {
        "device": cfg.device,
        "protocol": cfg.protocol,
        "robot": cfg.robot,
        "rate_hz": cfg.rate_hz,
        "index": participant_index(cfg.participant),
        **({"single": [cfg.task, cfg.mode, cfg.path]} if cfg.protocol == "single" else {}),
    }


def _shared_config(config: dict[str, Any]) -> dict[str, Any]:
    """The study configuration without the participant count (which grows per session)."""
    return {k: v for k, v in config.items() if k != "participants"}


def _open_store(cfg: SessionConfig, log: Callable[[str], None]) -> tuple[Any, list[Any], Any]:
    """(store, plans, study config): a new database, or the one to resume."""
    import json

    from cosurg.study.paths import learn_paths
    from cosurg.study.store import StudyStore

    out = cfg.out_dir
    out.mkdir(parents=True, exist_ok=True)
    db = out / DB_NAME
    study = _study_config(cfg)
    plans = _plans(cfg, study)
    wanted = json.loads(json.dumps(study.to_dict()))
    if db.exists():
        store = StudyStore.open(db)
        people = {p["id"]: p for p in store.participants()}
        me = people.get(cfg.participant)
        if _shared_config(store.study()["config"]) != _shared_config(wanted):
            store.close()
            raise ConfigError(
                f"{db}: the stored study configuration differs (rate, robot, seed or protocol "
                "options changed); use the same options, or another --out"
            )
        if me is None:  # a new participant of this study
            if any(p["kind"] != "live" for p in people.values()):
                store.close()
                raise StoreError(f"{db}: a simulated study; choose another --out for live sessions")
            store.add_participant(
                cfg.participant,
                _params(cfg),
                "live",
                participant_index(cfg.participant),
                [asdict(p) for p in plans],
            )
            log(f"cosurg live: participant {cfg.participant} added to {db}")
            return store, plans, study
        if not cfg.resume:
            store.close()
            raise StoreError(
                f"{db}: participant {cfg.participant} already has a session here; pass "
                "--resume to continue it, or choose another --participant"
            )
        if me["kind"] != "live" or me["params"].get("protocol") != cfg.protocol:
            store.close()
            raise ConfigError(
                f"{db}: participant {cfg.participant} was recorded with "
                f"{me['kind']} / protocol {me['params'].get('protocol')!r}; cannot resume it "
                f"with protocol {cfg.protocol!r}"
            )
        return store, plans, study
    log(f"cosurg live: learning the paths {list(study.paths)} (cached in {out / 'cache'})")
    learned = _learn(study, out / "cache")
    del learn_paths
    store = StudyStore.create(
        db,
        wanted,
        study.seed,
        [(cfg.participant, _params(cfg), "live")],
        [asdict(p) for p in plans],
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
    return store, plans, study


def _learn(study: Any, cache: Path) -> dict[int, Any]:
    from concurrent.futures import ProcessPoolExecutor

    from cosurg.study.paths import cache_file, cache_key, learn_paths, load_cache

    missing = [
        i for i in study.paths if load_cache(cache_file(cache, k := cache_key(i, study)), k) is None
    ]
    if len(missing) == 0:
        return learn_paths(study, cache)
    with ProcessPoolExecutor(max_workers=2) as pool:
        return learn_paths(study, cache, submit=pool.submit)


# --------------------------------------------------------------------------- devices
def _make_device(cfg: SessionConfig, study: Any) -> tuple[Any, Any]:
    """(input device, browser source or None)."""
    if cfg.device == "simulated":
        from cosurg.operators import SimulatedParticipant, sample_participants

        idx = participant_index(cfg.participant)
        params = sample_participants(idx + 1, cfg.seed)[idx]
        return SimulatedParticipant(params), None
    from cosurg.operators.live import LiveInput, make_device_source
    from cosurg.task.mapping import TeleopConfig

    kw: dict[str, Any] = {}
    if cfg.device == "udp":
        kw = {"host": cfg.host, "port": cfg.udp_port}
    source = make_device_source(cfg.device, **kw)
    teleop = getattr(source, "default_teleop", None)  # the gizmo moves the hand 1:1
    if teleop is None:
        teleop = TeleopConfig(motion_scale=study.task_config.motion_scale)
    dev = LiveInput(source, teleop)
    dev.open()
    return dev, (source if cfg.device == "browser" else None)


# --------------------------------------------------------------------------- session
class _Stop:
    """Why the running trial must stop: page e-stop, Ctrl-C, Ready (practice)."""

    def __init__(self, viewer: Any) -> None:
        self.viewer = viewer
        self.ctrl_c = threading.Event()
        self.ready_ends = False

    def reason(self) -> str:
        if self.ctrl_c.is_set():
            return "ctrl-c"
        v = self.viewer
        if v is not None:
            if v.estop_event.is_set():
                return "page"
            if self.ready_ends and v.ready_event.is_set():
                return "ready"
        return ""


def _poll(period_s: float, until: Callable[[], bool]) -> None:
    while not until():
        time.sleep(period_s)


def run_session(
    cfg: SessionConfig,
    log: Callable[[str], None] = print,
    *,
    on_url: Callable[[str], None] | None = None,
) -> SessionResult:
    """Run (or resume) a participant's session; see the module docstring.

    Raises:
        StoreError: the database exists and ``resume`` is False, or it cannot be resumed.
        ConfigError, DeviceError: a bad option or an absent device.
        KeyboardInterrupt: Ctrl-C (after the running trial was committed as aborted).
    """
    from cosurg.live.viewer import TrialScene
    from cosurg.live.viewer_process import ViewerProcess
    from cosurg.robot.registry import make_robot
    from cosurg.task.trajectory_follow import TrajectoryFollowTask

    t_wall = time.perf_counter()
    store, plans, study = _open_store(cfg, log)
    tcfg = study.task_config
    viewer: Any = None
    device: Any = None
    robot: Any = None
    old_handler: Any = None
    old_switch = sys.getswitchinterval()
    try:
        slot = LiveSlot(tcfg.shared.horizon, shared=True)
        device, browser_src = _make_device(cfg, study)
        robot = make_robot(cfg.robot)
        frame = tcfg.task_frame()
        if cfg.viewer:
            viewer = ViewerProcess(frame, tcfg.workspace, slot, host=cfg.host, port=cfg.port)
            if browser_src is not None:
                ws = tcfg.workspace
                viewer.attach_browser_source(browser_src, 0.5 * (ws.lo_mm + ws.hi_mm))
            log(f"cosurg live: open {viewer.url} in a browser")
            if on_url is not None:
                on_url(viewer.url)
        stop = _Stop(viewer)
        if threading.current_thread() is threading.main_thread():

            def _sigint(_sig: int, _frm: Any) -> None:
                if stop.ctrl_c.is_set():
                    raise KeyboardInterrupt
                stop.ctrl_c.set()
                if hasattr(device, "trigger_estop"):
                    device.trigger_estop()

            old_handler = signal.signal(signal.SIGINT, _sigint)
        sys.setswitchinterval(_SWITCH_INTERVAL_S)
        paths = store.paths()
        rows = {r["id"]: r for r in store.trials()}
        done_before = sum(1 for r in rows.values() if r["status"] != "pending")
        pending = [p for p in plans if rows[p.id]["status"] == "pending"]
        n_total = len(plans)

        def phase(state: str, text: str, trial: str = "", mode: str = "", **kw: bool) -> None:
            if viewer is not None:
                viewer.set_phase(state, text, trial, mode, **kw)

        def make_task(path: int, mode: str, disturbance: bool) -> Any:
            p = paths[path]
            shown = tcfg.shown_path(p["reference_mm"], p["planned_mm"])  # TaskConfig.reference
            task = TrajectoryFollowTask(shown, p["planned_mm"], mode, disturbance, tcfg, robot)
            # Warm the tick (compiled kernel dispatch, first-call paths) off the clock.
            task.reset(0, task.start_mm)
            for _ in range(3):
                task.tick(task.start_mm)
            return task

        def scene(task: Any, mode: str) -> None:
            if viewer is not None:
                viewer.show_trial(
                    TrialScene(
                        task.reference_mm,
                        task.planned_mm if mode == "auto" else None,
                        task.start_mm,
                        task.target_mm,
                        tcfg.target_radius_mm,
                    )
                )

        def publish_start(task: Any) -> None:
            slot.write(
                0,
                0.0,
                task.tool_mm,
                task.start_mm,
                task.controller.alpha,
                task.controller.rule_index,
                False,
                robot.measured_js(),
                task.controller.predicted_positions,
            )

        def wait_start(state_text: str, label: str, mode: str) -> bool:
            """Wait for Start (page, device, autostart); False on Ctrl-C."""
            if viewer is not None:
                viewer.start_event.clear()
            phase("waiting", state_text, label, mode, start=True)

            def started() -> bool:
                if stop.ctrl_c.is_set():
                    return True
                st = getattr(device, "status", None)
                if st is not None:
                    device.read(0.0, np.zeros(3))
                    if st.start_pressed:
                        return True
                    if cfg.autostart and not st.held:
                        return True
                elif cfg.autostart:
                    return True
                return viewer is not None and viewer.start_event.is_set()

            _poll(0.01, started)
            if viewer is not None:
                viewer.estop_event.clear()
            return not stop.ctrl_c.is_set()

        def run(task: Any, seed: int, device_seed: int) -> LiveTrialResult:
            # The pauses first (a full collection takes tens of ms, during which no sample
            # is received), then the device's reset right before the first tick: a pause
            # between the two would read as a device dropout and hold the whole trial.
            gc.collect()
            gc.disable()
            sched = _realtime(True)
            try:
                hand0 = device.reset(
                    task.reference_mm, task.start_mm, task.target_mm, tcfg.period_s, device_seed
                )
                task.reset(seed, hand0, device_seed)
                publish_start(task)
                res = run_live_trial(task, device, should_stop=stop.reason, slot=slot)
            finally:
                _realtime(False)
                gc.enable()
            return replace(res, scheduler=sched)

        # ---- familiarisation
        if cfg.protocol == "full" and not cfg.autostart and done_before == 0 and pending:
            first = pending[0]
            practice = make_task(first.path, "none", False)
            scene(practice, "none")
            publish_start(practice)
            text = (
                "**Familiarisation.** Move the tool along the white path to the red target, "
                "as often as you like; nothing is recorded. Press **Ready** when you are "
                "ready for the recorded trials."
            )
            if wait_start(text + " Press **Start** to begin practising.", "Practice", "none"):
                stop.ready_ends = True
                phase("practice", text, "Practice", "mode: none", ready=True)
                k = 0
                while not (stop.ctrl_c.is_set() or viewer is None or viewer.ready_event.is_set()):
                    res = run(practice, k, k)
                    k += 1
                    if res.aborted and res.abort_reason == "page":
                        viewer.estop_event.clear()
                        if not wait_start(
                            "E-stop pressed. Press **Start** to practise again, or **Ready**.",
                            "Practice",
                            "none",
                        ):
                            break
                stop.ready_ends = False
            if stop.ctrl_c.is_set():
                raise KeyboardInterrupt

        # ---- trials
        n_done = n_aborted = 0
        from cosurg.study.outcome import trial_outcome as _outcome

        def trial_outcome(rec: Any, reference: Any, tc: Any) -> dict[str, Any]:
            return _outcome(rec, reference, tc, ldlj_lowpass_hz=study.ldlj_lowpass_hz)

        for plan in pending:
            label = f"Trial {plan.order} of {n_total}"
            mode_label = (
                f"task {plan.task}{' (disturbance)' if plan.task == 2 else ''} · mode {plan.mode}"
            )
            task = make_task(plan.path, plan.mode, plan.disturbance)
            scene(task, plan.mode)
            publish_start(task)
            instructions = (
                f"**{label}.** Follow the white path from the blue start to the red target. "
                + ("The robot helps (green: its planned path). " if plan.mode != "none" else "")
                + ("A sudden push comes at t = 3 s. " if plan.disturbance else "")
                + "Press **Start** (or the device's start button) when ready."
            )
            if not wait_start(instructions, label, mode_label):
                raise KeyboardInterrupt
            phase("running", f"**{label}** is running. Reach the red target.", label, mode_label)
            from cosurg.task.trajectory_follow import trial_seeds

            _, device_seed = trial_seeds(plan.seed)
            res = run(task, plan.seed, device_seed)
            _commit(store, plan, res, task.reference_mm, tcfg, device, cfg, trial_outcome)
            if res.aborted:
                n_aborted += 1
                log(f"cosurg live: {label} aborted ({res.abort_reason}); saved as aborted")
                if res.abort_reason == "ctrl-c":
                    raise KeyboardInterrupt
                phase(
                    "estop",
                    f"**E-stop.** {label} was stopped and saved as aborted. Press "
                    "**Start** for the next trial.",
                    label,
                    mode_label,
                )
            else:
                n_done += 1
                s = res.stats
                log(
                    f"cosurg live: {label} ({plan.mode}, task {plan.task}, path {plan.path}): "
                    f"{'reached' if res.record.success else 'time limit'} in "
                    f"{res.record.n_ticks * tcfg.period_s:.1f} s; period error p99 "
                    f"{s.p99_s * 1e3:.3f} ms, missed {s.missed}"
                )
        # ---- questionnaire
        answered = False
        if cfg.questionnaire and viewer is not None:
            answered = _questionnaire(store, cfg, viewer, stop, phase)
        store.finish(time.perf_counter() - t_wall)
        report = _report(store, study, cfg.out_dir, time.perf_counter() - t_wall, log)
        return SessionResult(
            store.path,
            n_total,
            n_done,
            n_aborted,
            answered,
            viewer.url if viewer is not None else "",
            report,
        )
    finally:
        sys.setswitchinterval(old_switch)
        if old_handler is not None:
            signal.signal(signal.SIGINT, old_handler)
        if viewer is not None:
            viewer.close()
        if device is not None:
            device.close()
        if robot is not None:
            robot.close()
        store.close()


def _commit(
    store: Any,
    plan: Any,
    res: LiveTrialResult,
    reference: Any,
    tcfg: Any,
    device: Any,
    cfg: SessionConfig,
    trial_outcome: Any,
) -> None:
    from cosurg.study.runner import OPTIONAL_SAMPLE_FIELDS, SAMPLE_FIELDS

    rec = res.record
    samples = {name: np.asarray(getattr(rec, name)) for name in SAMPLE_FIELDS}
    for name in OPTIONAL_SAMPLE_FIELDS:
        if hasattr(rec, name):
            samples[name] = np.asarray(getattr(rec, name))
    samples["period_error_s"] = np.asarray(res.period_errors_s)
    if res.aborted:
        outcome: dict[str, Any] = {
            "n_ticks": rec.n_ticks,
            "duration_s": rec.n_ticks * tcfg.period_s,
        }
    else:
        outcome = trial_outcome(rec, reference, tcfg)
    stats = res.stats.to_dict()
    held = np.asarray(getattr(rec, "held", np.zeros(rec.n_ticks, bool)))
    stats.update(
        held_ticks=int(held.sum()),
        device=cfg.device,
        robot=cfg.robot,
        abort_reason=res.abort_reason,
        scheduler=res.scheduler,
        switch_interval_s=_SWITCH_INTERVAL_S,
    )
    counters = getattr(device, "trial_counters", None)
    if callable(counters):
        stats["device_counters"] = {k: int(v) for k, v in counters().items()}
    store.commit_trial(
        plan.id, samples, outcome, stats, status="aborted" if res.aborted else "done"
    )


def _report(
    store: Any, study: Any, out: Path, wall_s: float, log: Callable[[str], None]
) -> Path | None:
    """``OUT/report.html``: the study report of this database (``cosurg study``'s)."""
    from cosurg.study.paths import learn_paths
    from cosurg.study.report import ReportInputs, build_report

    try:
        learned = learn_paths(study, out / "cache")
        path = build_report(
            ReportInputs.from_store(store, study, learned, wall_s), out / "report.html"
        )
    except CosurgError as exc:  # e.g. too few trials for the statistics
        log(f"cosurg live: report not written ({exc})")
        return None
    log(f"cosurg live: report {path}")
    return Path(path)


def _questionnaire(
    store: Any, cfg: SessionConfig, viewer: Any, stop: _Stop, phase: Callable[..., None]
) -> bool:
    """Ask, store, confirm; True once answers of this participant are stored."""
    import queue

    from cosurg.study.protocol import LikertAnswer

    if any(a.participant == cfg.participant for a in store.answers()):
        phase("end", "Your answers are stored. Thank you, the session is over.")
        return True
    trials = [r for r in store.trials() if r["participant"] == cfg.participant]
    done = [r for r in trials if r["status"] != "pending"]
    modes = [m for m in ("none", "simple", "auto") if any(r["mode"] == m for r in done)]
    if not modes:
        return False
    viewer.ask_questionnaire(modes)
    phase(
        "questionnaire",
        "**Last step:** please answer the questionnaire below and press **Submit answers**.",
    )
    while not stop.ctrl_c.is_set():
        try:
            got = viewer.answers.get(timeout=0.1)
        except queue.Empty:
            continue
        try:
            store.add_answers(
                LikertAnswer(cfg.participant, mode, len(done), key, score)
                for (mode, key), score in sorted(got.items())
            )
        except CosurgError as exc:
            viewer.questionnaire_result(False, str(exc))
            continue
        viewer.questionnaire_result(True, "Your answers are stored. The session is over.")
        phase("end", "Thank you, the session is over. You can close this page.")
        time.sleep(0.3)  # let the page show the confirmation
        return True
    raise KeyboardInterrupt
