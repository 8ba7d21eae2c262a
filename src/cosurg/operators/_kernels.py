"""Compiled tick of the simulated participant (numba): :meth:`SimulatedParticipant.read`.

The one implementation of the participant's per-tick behaviour (see
:mod:`cosurg.operators.simulated` for the model); ``SimulatedParticipant.read`` and the
compiled trial loop (:mod:`cosurg.task._trial_kernel`) both call :func:`read`. The
state lives in arrays that ``SimulatedParticipant.reset`` fills:

* ``pp`` (P_SIZE,) parameters: the ``P_*`` indices below;
* ``pg`` (9, n_seg + 1) the perceived path: rows X, Y, Z (segment starts), DX, DY, DZ
  (segments), IL2 (1 / length^2), IL (1 / length), and CUM (arc length at each point,
  n_seg + 1 entries; the other rows have n_seg);
* ``st`` (S_SIZE,) float state: the ``S_*`` indices; each plan is 24 floats at
  S_PI (intended) and S_PE (executed): h0 (3), D (3), ve (3), then the quintic
  coefficients c1..c5 of x, y and z;
* ``si`` (I_SIZE,) int state: the ``I_*`` indices;
* ``rb`` (6, n_buf) the delay line: seen tool x, y, z and intended hand x, y, z;
* ``noise`` (n_blocks, NOISE_BLOCK) standard normals, drawn in blocks from the trial's
  generator; triple c (three normals) is ``noise[c // TRIPLES, 3 (c % TRIPLES) :][:3]``
  (a block's last triple is never used, as when a block was drawn only once fewer
  than six normals were left). A read uses at most two triples: the caller keeps a
  block ahead (:func:`noise_ok`);
* ``onsets`` (max_onsets,) the logged onset times [s].

Arithmetic is the former pure-Python code's, operation for operation (no fastmath).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

_jit = njit(cache=True, error_model="numpy", nogil=True)

EPS_S = 1e-9
NOISE_BLOCK = 3 * 2048
TRIPLES = NOISE_BLOCK // 3 - 1  # triples used per block

# pp
P_REFRACTORY, P_DEAD_ZONE, P_SPEED, P_LOOKAHEAD_S, P_SUB, P_SDN = 0, 1, 2, 3, 4, 5
P_LOOKAHEAD_MM, P_S, P_TARGET, P_A1, P_A2, P_B = 6, 7, 8, 11, 12, 13
P_SIZE = 14
# pg rows
G_X, G_DX, G_IL2, G_IL, G_CUM = 0, 3, 6, 7, 8
# st
S_LAST, S_HI, S_T_ON, S_T, S_T_LAST, S_W1, S_W2, S_REACH = 0, 3, 6, 7, 8, 9, 12, 15
S_PI, S_PE = 16, 40
S_SIZE = 64
# si
I_K, I_J, I_JA, I_C, I_N_ONSETS, I_NBUF = 0, 1, 2, 3, 4, 5
I_SIZE = 6


@_jit
def noise_ok(si: IntArray, noise: FloatArray) -> bool:
    """Whether ``noise`` holds the (up to) two triples the next read may use."""
    return (si[I_C] + 1) // TRIPLES < noise.shape[0]


@_jit
def _quintic(st: FloatArray, o: int, d: float, v0: float, a0: float, v1: float, T: float) -> None:
    """Minimum-jerk coefficients c1..c5 (x(s) = sum c_i s^i, s = t/T) into st[o:o+5].

    Boundary conditions x(0) = 0, x'(0) = v0, x''(0) = a0, x(T) = d, x'(T) = v1, x''(T) = 0.
    """
    v0n, a0n, v1n = v0 * T, a0 * T * T, v1 * T
    st[o] = v0n
    st[o + 1] = 0.5 * a0n
    st[o + 2] = 10.0 * d - 6.0 * v0n - 4.0 * v1n - 1.5 * a0n
    st[o + 3] = -15.0 * d + 8.0 * v0n + 7.0 * v1n + 1.5 * a0n
    st[o + 4] = 6.0 * d - 3.0 * v0n - 3.0 * v1n - 0.5 * a0n


@_jit
def plan_pos(st: FloatArray, o: int, tau: float, T: float) -> tuple[float, float, float]:
    """Position of the plan at st[o:] ``tau`` seconds after its onset [mm]."""
    if tau < T:
        s = tau / T
        c = o + 9
        x = st[o] + s * (
            st[c] + s * (st[c + 1] + s * (st[c + 2] + s * (st[c + 3] + s * st[c + 4])))
        )
        c += 5
        y = st[o + 1] + s * (
            st[c] + s * (st[c + 1] + s * (st[c + 2] + s * (st[c + 3] + s * st[c + 4])))
        )
        c += 5
        z = st[o + 2] + s * (
            st[c] + s * (st[c + 1] + s * (st[c + 2] + s * (st[c + 3] + s * st[c + 4])))
        )
        return x, y, z
    r = tau - T
    return (
        st[o] + st[o + 3] + st[o + 6] * r,
        st[o + 1] + st[o + 4] + st[o + 7] * r,
        st[o + 2] + st[o + 5] + st[o + 8] * r,
    )


@_jit
def _plan_vel_acc(st: FloatArray, o: int, axis: int, s: float, T: float) -> tuple[float, float]:
    c = o + 9 + 5 * axis
    c0, c1, c2, c3, c4 = st[c], st[c + 1], st[c + 2], st[c + 3], st[c + 4]
    v = (c0 + s * (2 * c1 + s * (3 * c2 + s * (4 * c3 + s * 5 * c4)))) / T
    a = (2 * c1 + s * (6 * c2 + s * (12 * c3 + s * 20 * c4))) / (T * T)
    return v, a


@_jit
def plan_state(
    st: FloatArray, o: int, tau: float, T: float
) -> tuple[float, float, float, float, float, float]:
    """Velocity [mm/s] and acceleration [mm/s^2] of the plan at st[o:], ``tau`` s after onset."""
    if tau >= T:
        return st[o + 6], st[o + 7], st[o + 8], 0.0, 0.0, 0.0
    s = tau / T
    vx, ax = _plan_vel_acc(st, o, 0, s, T)
    vy, ay = _plan_vel_acc(st, o, 1, s, T)
    vz, az = _plan_vel_acc(st, o, 2, s, T)
    return vx, vy, vz, ax, ay, az


@_jit
def _set_plan(
    st: FloatArray, o: int, h0x: float, h0y: float, h0z: float,
    dx: float, dy: float, dz: float, vx: float, vy: float, vz: float,
    v0x: float, v0y: float, v0z: float, a0x: float, a0y: float, a0z: float, T: float,
) -> None:  # fmt: skip
    st[o], st[o + 1], st[o + 2] = h0x, h0y, h0z
    st[o + 3], st[o + 4], st[o + 5] = dx, dy, dz
    st[o + 6], st[o + 7], st[o + 8] = vx, vy, vz
    _quintic(st, o + 9, dx, v0x, a0x, vx, T)
    _quintic(st, o + 14, dy, v0y, a0y, vy, T)
    _quintic(st, o + 19, dz, v0z, a0z, vz, T)


@_jit
def _seg_d2(j: int, px: float, py: float, pz: float, pg: FloatArray) -> tuple[float, float]:
    """Squared distance from p to segment j and the projection parameter u in [0, 1]."""
    ax, ay, az = px - pg[G_X, j], py - pg[G_X + 1, j], pz - pg[G_X + 2, j]
    dx, dy, dz = pg[G_DX, j], pg[G_DX + 1, j], pg[G_DX + 2, j]
    u = (ax * dx + ay * dy + az * dz) * pg[G_IL2, j]
    u = 0.0 if u < 0.0 else (1.0 if u > 1.0 else u)
    ex, ey, ez = ax - u * dx, ay - u * dy, az - u * dz
    return ex * ex + ey * ey + ez * ez, u


@_jit
def _check(
    t: float, tau: float, hx: float, hy: float, hz: float, px: float, py: float, pz: float,
    pp: FloatArray, pg: FloatArray, st: FloatArray, si: IntArray, noise: FloatArray,
    onsets: FloatArray,
) -> None:  # fmt: skip
    """Event trigger: start a new sub-movement if the plan's error exceeds the dead zone.

    (hx, hy, hz) is the intended hand now, (px, py, pz) the estimated tool now.
    """
    nseg = pg.shape[1] - 1
    # closest point on the perceived path: local descent from the previous segment
    j = si[I_J]
    best, ub = _seg_d2(j, px, py, pz, pg)
    for step in (1, -1):
        while 0 <= j + step < nseg:
            d2, u = _seg_d2(j + step, px, py, pz, pg)
            if d2 >= best:
                break
            j, best, ub = j + step, d2, u
    si[I_J] = j
    cum = pg[G_CUM]
    s_aim = cum[j] + ub * (cum[j + 1] - cum[j]) + pp[P_LOOKAHEAD_MM]

    o = S_PI
    if s_aim >= pp[P_S]:  # the target is within the look-ahead: reach it
        ax, ay, az = pp[P_TARGET], pp[P_TARGET + 1], pp[P_TARGET + 2]
        if st[S_REACH] != 0.0:  # predicted miss of the intended end point
            ex = px + (st[o] + st[o + 3] - hx) - ax
            ey = py + (st[o + 1] + st[o + 4] - hy) - ay
            ez = pz + (st[o + 2] + st[o + 5] - hz) - az
            e2 = ex * ex + ey * ey + ez * ez
        else:
            e2 = math.inf
        reach = True
    else:
        ja = si[I_JA]
        while ja < nseg - 1 and cum[ja + 1] <= s_aim:
            ja += 1
        while ja > 0 and cum[ja] > s_aim:
            ja -= 1
        si[I_JA] = ja
        u = (s_aim - cum[ja]) * pg[G_IL, ja]
        ax = pg[G_X, ja] + u * pg[G_DX, ja]
        ay = pg[G_X + 1, ja] + u * pg[G_DX + 1, ja]
        az = pg[G_X + 2, ja] + u * pg[G_DX + 2, ja]
        L = pp[P_LOOKAHEAD_S]  # miss of the aim point if the planned velocity is kept
        ex = px + st[o + 6] * L - ax
        ey = py + st[o + 7] * L - ay
        ez = pz + st[o + 8] * L - az
        e2 = ex * ex + ey * ey + ez * ez
        reach = False
    dzm = pp[P_DEAD_ZONE]
    if e2 <= dzm * dzm:
        return

    # onset of a new sub-movement, from each plan's current state
    T_old = st[S_T]
    vix, viy, viz, aix, aiy, aiz = plan_state(st, S_PI, tau, T_old)
    xex, xey, xez = plan_pos(st, S_PE, tau, T_old)
    vxx, vxy, vxz, axx, axy, axz = plan_state(st, S_PE, tau, T_old)
    c = si[I_C]
    b, k = c // TRIPLES, 3 * (c % TRIPLES)
    z0, z1, z2 = noise[b, k], noise[b, k + 1], noise[b, k + 2]
    si[I_C] = c + 1
    sdn = pp[P_SDN]
    if reach:
        dx, dy, dz = ax - px, ay - py, az - pz
        mag = math.sqrt(dx * dx + dy * dy + dz * dz)
        if mag:
            along = (vix * dx + viy * dy + viz * dz) / mag
            along = along if along > 0.0 else 0.0
        else:
            along = 0.0
        T = 2.0 * mag / (along + 0.5 * pp[P_SPEED])
        T = pp[P_SUB] if not T > pp[P_SUB] else T
        sd = sdn * mag  # Harris & Wolpert 1998: SD grows with the command
        dex, dey, dez = dx + sd * z0, dy + sd * z1, dz + sd * z2
        v1x = v1y = v1z = 0.0
        vex = vey = vez = 0.0
    else:
        L = pp[P_LOOKAHEAD_S]
        v1x, v1y, v1z = (ax - px) / L, (ay - py) / L, (az - pz) / L
        sd = sdn * math.sqrt(v1x * v1x + v1y * v1y + v1z * v1z)
        vex, vey, vez = v1x + sd * z0, v1y + sd * z1, v1z + sd * z2
        T = pp[P_SUB]
        h = 0.5 * T  # displacement of a smooth velocity change over T
        dx, dy, dz = h * (vix + v1x), h * (viy + v1y), h * (viz + v1z)
        dex, dey, dez = h * (vxx + vex), h * (vxy + vey), h * (vxz + vez)
    _set_plan(st, S_PI, hx, hy, hz, dx, dy, dz, v1x, v1y, v1z, vix, viy, viz, aix, aiy, aiz, T)
    _set_plan(
        st, S_PE, xex, xey, xez, dex, dey, dez, vex, vey, vez, vxx, vxy, vxz, axx, axy, axz, T
    )
    st[S_T] = T
    st[S_T_ON] = t
    st[S_REACH] = 1.0 if reach else 0.0
    st[S_T_LAST] = t
    n = si[I_N_ONSETS]
    if n < onsets.shape[0]:
        onsets[n] = t
        si[I_N_ONSETS] = n + 1


@_jit
def read(
    t_s: float, x: float, y: float, z: float, pp: FloatArray, pg: FloatArray, st: FloatArray,
    si: IntArray, rb: FloatArray, noise: FloatArray, onsets: FloatArray,
) -> tuple[float, float, float]:  # fmt: skip
    """``SimulatedParticipant.read``: the hand [mm] for time ``t_s`` and the tool (x, y, z).

    A non-finite tool reading is a dropped sample (the last valid one is kept). The
    caller guarantees :func:`noise_ok`.
    """
    if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
        st[S_LAST], st[S_LAST + 1], st[S_LAST + 2] = x, y, z
    else:
        x, y, z = st[S_LAST], st[S_LAST + 1], st[S_LAST + 2]
    k = si[I_K]
    nb = si[I_NBUF]
    i = k % nb
    rb[0, i], rb[1, i], rb[2, i] = x, y, z
    rb[3, i], rb[4, i], rb[5, i] = st[S_HI], st[S_HI + 1], st[S_HI + 2]  # intended hand
    si[I_K] = k + 1

    tau = t_s - st[S_T_ON]
    hx, hy, hz = plan_pos(st, S_PI, tau, st[S_T])
    if t_s - st[S_T_LAST] >= pp[P_REFRACTORY] - EPS_S:
        j = (k + 1) % nb  # the slot written delay ticks ago
        px = rb[0, j] + hx - rb[3, j]  # forward model: seen tool + own motion since
        py = rb[1, j] + hy - rb[4, j]
        pz = rb[2, j] + hz - rb[5, j]
        _check(t_s, tau, hx, hy, hz, px, py, pz, pp, pg, st, si, noise, onsets)
    st[S_HI], st[S_HI + 1], st[S_HI + 2] = hx, hy, hz
    ex, ey, ez = plan_pos(st, S_PE, t_s - st[S_T_ON], st[S_T])

    # tremor (AR(2) per axis), already scaled to the task frame
    c = si[I_C]
    b, kk = c // TRIPLES, 3 * (c % TRIPLES)
    a1, a2, bb = pp[P_A1], pp[P_A2], pp[P_B]
    wx = a1 * st[S_W1] + a2 * st[S_W2] + bb * noise[b, kk]
    wy = a1 * st[S_W1 + 1] + a2 * st[S_W2 + 1] + bb * noise[b, kk + 1]
    wz = a1 * st[S_W1 + 2] + a2 * st[S_W2 + 2] + bb * noise[b, kk + 2]
    si[I_C] = c + 1
    st[S_W2], st[S_W2 + 1], st[S_W2 + 2] = st[S_W1], st[S_W1 + 1], st[S_W1 + 2]
    st[S_W1], st[S_W1 + 1], st[S_W1 + 2] = wx, wy, wz
    return ex + wx, ey + wy, ez + wz
