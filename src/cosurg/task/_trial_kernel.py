"""The compiled task tick and trial loop (numba): kinematic PSM, built-in arbitration.

:func:`task_tick` is :meth:`TrajectoryFollowTask.tick` for the kinematic backend
(:class:`~cosurg.robot.kinematic.KinematicPSM`) and a controller whose prediction and
arbitration are compiled (the LMS predictor, ``none | simple | auto``): the
disturbance, the shared-control tick (:func:`cosurg.control._kernels.step`), the
records, the task-to-base mapping, ``servo_cp`` (:func:`cosurg.robot._kernels.solve`),
the robot's rate-limited step (:func:`cosurg.robot._kernels.rate_limit`), the
measured tip (:func:`cosurg.robot._kernels.fk`) and the success test.
:func:`run_ticks` is :func:`~cosurg.task.trajectory_follow.run_trial`'s loop with a
:class:`~cosurg.operators.SimulatedParticipant` (:func:`cosurg.operators._kernels.read`)
as the device. Both call the same compiled functions as the Python objects do, so a
trial gives the same numbers whichever path runs it; other backends, devices and
policies take the Python tick, which calls the objects' methods.

numba keys a cached function on its own source file only; this module's cache is
dropped at import when the kernel modules it calls have changed
(:func:`_drop_stale_cache`).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
from numba import njit
from numpy.typing import NDArray

from cosurg.control import _kernels as C
from cosurg.operators import _kernels as P
from cosurg.robot import _kernels as R

FloatArray = NDArray[np.float64]

_jit = njit(cache=True, error_model="numpy", nogil=True)

RUNNING, SUCCESS, TIME_LIMIT = 0, 1, 2
MM_PER_M = 1000.0  # as cosurg.task.mapping.MM_PER_M


@_jit
def task_tick(
    hx: float, hy: float, hz: float, k: int, task: FloatArray,
    geo: FloatArray, par: NDArray[np.void], w: FloatArray, x: FloatArray, last: FloatArray,
    count: NDArray[np.int64], win: FloatArray, pred_hand: FloatArray, pred_tool: FloatArray,
    vec: FloatArray, fz: FloatArray, cs: FloatArray,
    goal: FloatArray, setpoint: FloatArray, q_home: FloatArray, lo: FloatArray, hi: FloatArray,
    max_step: FloatArray, pose: FloatArray, qs: FloatArray, qout: FloatArray, work: FloatArray,
    frame: FloatArray, tool: FloatArray,
    t_rec: FloatArray, hand_rec: FloatArray, pred_rec: FloatArray, pred_hand_rec: FloatArray,
    ua_rec: FloatArray, alpha_rec: FloatArray, rule_rec: NDArray[np.int8], cmd_rec: FloatArray,
    meas_rec: FloatArray, q_rec: FloatArray, clamped_rec: NDArray[np.bool_],
    held_rec: NDArray[np.bool_],
) -> int:  # fmt: skip
    """Tick k with the hand (hx, hy, hz) [mm]; returns RUNNING, SUCCESS or TIME_LIMIT.

    ``task`` holds (period_s, k_dist, dx, dy, dz, r2, tx, ty, tz, tip offset, the
    robot's time_s, advanced by period_s as ``robot.step`` does); ``frame``
    (3, 4) is [R | t] of T_base_task (t in m); ``tool`` (3,) the measured tip [mm],
    updated.
    """
    period = task[0]
    t = k * period
    if k >= task[1]:
        hx, hy, hz = hx + task[2], hy + task[3], hz + task[4]
    hand_rec[k, 0], hand_rec[k, 1], hand_rec[k, 2] = hx, hy, hz
    C.step(geo, par, w, x, last, count, win, pred_hand, pred_tool, vec, fz, cs, hx, hy, hz)
    held_rec[k] = False
    t_rec[k] = t
    cx, cy, cz = vec[0, 0], vec[0, 1], vec[0, 2]
    record_all = not par[0].lean  # else outcome only: no command, track, u_a, q, clamp
    for i in range(pred_hand.shape[0]):  # loops: numba's slice assignment costs ~1 us
        for a in range(3):
            pred_hand_rec[k, i, a] = pred_hand[i, a]
    if record_all:
        cmd_rec[k, 0], cmd_rec[k, 1], cmd_rec[k, 2] = cx, cy, cz
        for i in range(pred_tool.shape[0]):
            for a in range(3):
                pred_rec[k, i, a] = pred_tool[i, a]
        ua_rec[k, 0], ua_rec[k, 1], ua_rec[k, 2] = vec[1, 0], vec[1, 1], vec[1, 2]
    alpha_rec[k] = cs[C.C_ALPHA]
    rule_rec[k] = int(cs[C.C_RULE])
    # TaskFrame.pose_into, then servo_cp
    px, py, pz = cx / MM_PER_M, cy / MM_PER_M, cz / MM_PER_M
    for i in range(3):
        pose[i, 3] = frame[i, 0] * px + frame[i, 1] * py + frame[i, 2] * pz + frame[i, 3]
    off = task[9]
    code, _ = R.solve(pose, goal, q_home, lo, hi, off, qout, qs, work)
    for i in range(6):
        goal[i] = qout[i]
    if record_all:
        clamped_rec[k] = code != R.OK
    # robot.step(period): the setpoint moves toward the goal within the speed limits
    R.rate_limit(setpoint, goal, max_step, setpoint)
    task[10] += period
    if record_all:
        for i in range(6):
            q_rec[k, i] = setpoint[i]
    R.fk(setpoint, off, work)  # measured_cp, then TaskFrame.position_into
    mx = work[0, 3] - frame[0, 3]
    my = work[1, 3] - frame[1, 3]
    mz = work[2, 3] - frame[2, 3]
    for i in range(3):
        tool[i] = (frame[0, i] * mx + frame[1, i] * my + frame[2, i] * mz) * MM_PER_M
    meas_rec[k, 0], meas_rec[k, 1], meas_rec[k, 2] = tool[0], tool[1], tool[2]
    ex, ey, ez = tool[0] - task[6], tool[1] - task[7], tool[2] - task[8]
    if ex * ex + ey * ey + ez * ez <= task[5]:
        return SUCCESS
    if k + 1 >= t_rec.shape[0]:
        return TIME_LIMIT
    return RUNNING


@_jit
def run_ticks(
    k: int, pp: FloatArray, pg: FloatArray, st: FloatArray, si: NDArray[np.int64],
    rb: FloatArray, noise: FloatArray, onsets: FloatArray, task: FloatArray,
    geo: FloatArray, par: NDArray[np.void], w: FloatArray, x: FloatArray, last: FloatArray,
    count: NDArray[np.int64], win: FloatArray, pred_hand: FloatArray, pred_tool: FloatArray,
    vec: FloatArray, fz: FloatArray, cs: FloatArray,
    goal: FloatArray, setpoint: FloatArray, q_home: FloatArray, lo: FloatArray, hi: FloatArray,
    max_step: FloatArray, pose: FloatArray, qs: FloatArray, qout: FloatArray, work: FloatArray,
    frame: FloatArray, tool: FloatArray,
    t_rec: FloatArray, hand_rec: FloatArray, pred_rec: FloatArray, pred_hand_rec: FloatArray,
    ua_rec: FloatArray, alpha_rec: FloatArray, rule_rec: NDArray[np.int8], cmd_rec: FloatArray,
    meas_rec: FloatArray, q_rec: FloatArray, clamped_rec: NDArray[np.bool_],
    held_rec: NDArray[np.bool_],
) -> tuple[int, int]:  # fmt: skip
    """Ticks from k on, the participant reading the tool each tick, until the trial
    ends or the participant's noise blocks run out (the caller draws more and calls
    again).

    Returns:
        ``(k, status)``: the ticks run so far and SUCCESS, TIME_LIMIT or RUNNING.
    """
    period = task[0]
    while P.noise_ok(si, noise):
        hx, hy, hz = P.read(
            k * period, tool[0], tool[1], tool[2], pp, pg, st, si, rb, noise, onsets
        )
        status = task_tick(
            hx, hy, hz, k, task, geo, par, w, x, last, count, win, pred_hand, pred_tool, vec,
            fz, cs, goal, setpoint, q_home, lo, hi, max_step, pose, qs, qout, work, frame,
            tool, t_rec, hand_rec, pred_rec, pred_hand_rec, ua_rec, alpha_rec, rule_rec,
            cmd_rec, meas_rec, q_rec, clamped_rec, held_rec,
        )  # fmt: skip
        k += 1
        if status != RUNNING:
            return k, status
    return k, RUNNING


def _drop_stale_cache() -> None:
    """Delete this module's numba cache if the kernel modules it calls changed since it
    was written (a digest of their sources is kept next to it)."""
    sources = b"".join(Path(m.__file__ or "").read_bytes() for m in (C, P, R))
    digest = hashlib.sha256(sources).hexdigest()
    try:
        cache_dir = Path(run_ticks._cache._cache_path)  # type: ignore[attr-defined]
        stamp = cache_dir / "_trial_kernel.deps"
        if stamp.is_file() and stamp.read_text() == digest:
            return
        for f in cache_dir.glob("_trial_kernel.*.nb[ic]"):
            f.unlink(missing_ok=True)
        cache_dir.mkdir(parents=True, exist_ok=True)
        stamp.write_text(digest)
    except (OSError, AttributeError):  # no cache to keep fresh: numba compiles as needed
        pass


_drop_stale_cache()
