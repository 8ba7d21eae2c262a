"""Compiled per-tick maths of the PSM (numba): closed-form FK and IK with limits, rate limit.

The one implementation of these operations: :class:`~cosurg.robot.psm.PSMKinematics`
(``forward`` of one configuration, ``solve``, ``clamp``), :func:`cosurg.robot.base.rate_limit`
and the compiled trial loop (:mod:`cosurg.task._trial_kernel`) all call them. The
batched DH chain (:func:`cosurg.robot.psm.frames`) stays NumPy and is the independent
reference the tests compare :func:`fk` against.

Scalar code on floats, no allocation: each function writes into arrays it is given.
Imported on first use (it imports numba); compiled once and cached on disk.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

_jit = njit(cache=True, error_model="numpy", nogil=True)

# DH constants (psm.py's table): the shaft end is at q3 + D_SHAFT_END along the shaft.
D_SHAFT_END = -0.4318 + 0.4162
A5 = 0.0091
TWO_PI = 2.0 * math.pi
POSE_TOL = 1e-7  # largest entry of FK(q) - target for a solved pose to count as reached
ROT_TOL = 1e-6  # largest entry of R^T R - I for a rotation

# solve() result codes (psm.py turns them into IKResult.reason).
OK, NON_FINITE, NOT_ROTATION, DEGENERATE, LIMITS, UNREACHABLE = 0, 1, 2, 3, 4, 5


@_jit
def fk(q: FloatArray, off: float, out: FloatArray) -> None:
    """T_base_tip (4, 4) [m] of joints q (6,) into ``out``; tip ``off`` m along the tip's z."""
    q1, q2, q3, q4, q5, q6 = q[0], q[1], q[2], q[3], q[4], q[5]
    c1, s1, c2, s2 = math.cos(q1), math.sin(q1), math.cos(q2), math.sin(q2)
    c4, s4, c5, s5 = math.cos(q4), math.sin(q4), math.cos(q5), math.sin(q5)
    c6, s6 = math.cos(q6), math.sin(q6)
    x3x, x3y, x3z = -s1 * s2, -c2, c1 * s2
    y3x, y3y, y3z = -c1, 0.0, -s1
    z3x, z3y, z3z = c2 * s1, -s2, -c2 * c1
    # Frame 5 in frame 3: x5 = (c4 s5, s4 s5, c5), y5 = (c4 c5, s4 c5, -s5), z5 = (-s4, c4, 0).
    a, b, c = c4 * s5, s4 * s5, c5
    x5x, x5y, x5z = (
        a * x3x + b * y3x + c * z3x,
        a * x3y + b * y3y + c * z3y,
        a * x3z + b * y3z + c * z3z,
    )
    a, b, c = c4 * c5, s4 * c5, -s5
    y5x, y5y, y5z = (
        a * x3x + b * y3x + c * z3x,
        a * x3y + b * y3y + c * z3y,
        a * x3z + b * y3z + c * z3z,
    )
    a, b = -s4, c4
    z5x, z5y, z5z = a * x3x + b * y3x, a * x3y + b * y3y, a * x3z + b * y3z
    # Frame 6 in frame 5: x6 = (s6, 0, c6), y6 = (c6, 0, -s6).
    x6x, x6y, x6z = s6 * x5x + c6 * z5x, s6 * x5y + c6 * z5y, s6 * x5z + c6 * z5z
    y6x, y6y, y6z = c6 * x5x - s6 * z5x, c6 * x5y - s6 * z5y, c6 * x5z - s6 * z5z
    r = q3 + D_SHAFT_END
    # R_6_tip: x_tip = -y5 (= -z6), y_tip = -x6, z_tip = y6; the tip is off along y6.
    out[0, 0], out[1, 0], out[2, 0] = -y5x, -y5y, -y5z
    out[0, 1], out[1, 1], out[2, 1] = -x6x, -x6y, -x6z
    out[0, 2], out[1, 2], out[2, 2] = y6x, y6y, y6z
    out[0, 3] = r * z3x + A5 * x5x + off * y6x
    out[1, 3] = r * z3y + A5 * x5y + off * y6y
    out[2, 3] = r * z3z + A5 * x5z + off * y6z
    out[3, 0], out[3, 1], out[3, 2], out[3, 3] = 0.0, 0.0, 0.0, 1.0


@_jit
def ik(
    T: FloatArray, q4_ref: float, off: float, q4_lo: float, q4_hi: float, out: FloatArray
) -> bool:
    """Closed-form IK through the RCM, no limits (psm.inverse_unclamped); joints into ``out``.

    Returns:
        False when the target is degenerate (on the RCM, or a wrist-yaw axis through it).
    """
    r00, r02, px = T[0, 0], T[0, 2], T[0, 3]
    r10, r12, py = T[1, 0], T[1, 2], T[1, 3]
    r20, r22, pz = T[2, 0], T[2, 2], T[2, 3]
    # R_6_tip gives z6 = -x_tip and y6 = z_tip.
    z6x, z6y, z6z = -r00, -r10, -r20
    p6x, p6y, p6z = px - off * r02, py - off * r12, pz - off * r22
    h = p6x * z6x + p6y * z6y + p6z * z6z
    vx, vy, vz = p6x - h * z6x, p6y - h * z6y, p6z - h * z6z
    nv = math.sqrt(vx * vx + vy * vy + vz * vz)
    if not nv > 1e-9:
        return False
    k = A5 / nv
    x, y, z = p6x - k * vx, p6y - k * vy, p6z - k * vz  # p5, end of the shaft
    r = math.sqrt(x * x + y * y + z * z)
    if not r > 1e-9:
        return False
    # Shaft axis z3 = (cos q2 sin q1, -sin q2, -cos q2 cos q1) points at p5.
    q1 = math.atan2(x, -z)
    q2 = math.atan2(-y, math.hypot(x, z))
    q3 = r - D_SHAFT_END
    c1, s1, c2, s2 = math.cos(q1), math.sin(q1), math.cos(q2), math.sin(q2)
    x3x, x3y, x3z = -s1 * s2, -c2, c1 * s2
    y3x, y3z = -c1, -s1
    z3x, z3y, z3z = c2 * s1, -s2, -c2 * c1
    # z6 in frame 3 = (cos q5 cos q4, cos q5 sin q4, -sin q5).
    a = x3x * z6x + x3y * z6y + x3z * z6z
    b = y3x * z6x + y3z * z6z
    c = z3x * z6x + z3y * z6y + z3z * z6z
    q4 = math.atan2(b, a)
    q5 = math.atan2(-c, math.hypot(a, b))
    # In frame 5, y6 = z_tip = (cos q6, 0, -sin q6); in frame 3,
    # x5 = (c4 s5, s4 s5, c5) and z5 = (-s4, c4, 0).
    c4, s4, c5, s5 = math.cos(q4), math.sin(q4), math.cos(q5), math.sin(q5)
    dx3 = x3x * r02 + x3y * r12 + x3z * r22
    dy3 = y3x * r02 + y3z * r22
    dz3 = z3x * r02 + z3y * r12 + z3z * r22
    q6 = math.atan2(s4 * dx3 - c4 * dy3, c4 * s5 * dx3 + s4 * s5 * dy3 + c5 * dz3)
    q4 += TWO_PI * np.rint((q4_ref - q4) / TWO_PI)  # the nearest turn (half to even)
    if q4 > q4_hi:
        q4 -= TWO_PI
    elif q4 < q4_lo:
        q4 += TWO_PI
    out[0], out[1], out[2], out[3], out[4], out[5] = q1, q2, q3, q4, q5, q6
    return True


@_jit
def clamp(
    q: FloatArray, lo: FloatArray, hi: FloatArray, T: FloatArray, check_pose: bool,
    off: float, out: FloatArray, work: FloatArray,
) -> tuple[int, int]:  # fmt: skip
    """``out = clip(q, lo, hi)`` (6,); with ``check_pose``, FK(out) is compared with T.

    ``work`` is a (4, 4) scratch array.

    Returns:
        ``(code, hit)``: OK, LIMITS or UNREACHABLE, and the bit mask of the joints
        clipped (bit i for joint i).
    """
    hit = 0
    for i in range(6):
        v = q[i]
        c = lo[i] if v < lo[i] else hi[i] if v > hi[i] else v
        if c != v:
            hit |= 1 << i
        out[i] = c
    if hit:
        return LIMITS, hit
    if check_pose:
        fk(out, off, work)
        err = 0.0
        for i in range(4):
            for j in range(4):
                e = abs(work[i, j] - T[i, j])
                err = e if e > err else err
        if not err <= POSE_TOL:
            return UNREACHABLE, 0
    return OK, 0


@_jit
def solve(
    T: FloatArray, q_ref: FloatArray, q_home: FloatArray, lo: FloatArray, hi: FloatArray,
    off: float, out: FloatArray, q: FloatArray, work: FloatArray,
) -> tuple[int, int]:  # fmt: skip
    """IK with the command limits (``PSMKinematics.solve``): joints (6,) into ``out``.

    A non-finite ``q_ref`` is replaced by ``q_home``; it is clipped to the limits and
    kept when the target is non-finite, not a rotation, or degenerate. ``q`` (6,) and
    ``work`` (4, 4) are scratch arrays.

    Returns:
        ``(code, hit)`` as :func:`clamp` (or NON_FINITE, NOT_ROTATION, DEGENERATE, 0).
    """
    finite = True
    for i in range(6):
        if not math.isfinite(q_ref[i]):
            finite = False
    for i in range(6):
        v = q_ref[i] if finite else q_home[i]
        out[i] = lo[i] if v < lo[i] else hi[i] if v > hi[i] else v
    for i in range(4):
        for j in range(4):
            if not math.isfinite(T[i, j]):
                return NON_FINITE, 0
    err = 0.0
    for i in range(3):
        for j in range(3):
            g = T[0, i] * T[0, j] + T[1, i] * T[1, j] + T[2, i] * T[2, j]
            e = abs(g - (1.0 if i == j else 0.0))
            err = e if e > err else err
    det = (
        T[0, 0] * (T[1, 1] * T[2, 2] - T[1, 2] * T[2, 1])
        - T[0, 1] * (T[1, 0] * T[2, 2] - T[1, 2] * T[2, 0])
        + T[0, 2] * (T[1, 0] * T[2, 1] - T[1, 1] * T[2, 0])
    )
    if err > ROT_TOL or det < 0.0:
        return NOT_ROTATION, 0
    if not ik(T, out[3], off, lo[3], hi[3], q):
        return DEGENERATE, 0
    return clamp(q, lo, hi, T, True, off, out, work)


@_jit
def rate_limit(q_from: FloatArray, q_to: FloatArray, max_step: FloatArray, out: FloatArray) -> None:
    """Step from ``q_from`` toward ``q_to`` with |step_i| <= max_step_i, into ``out`` (n,).

    The step is scaled uniformly (the joint-space direction is kept); ``out`` may be
    ``q_from``.
    """
    n = q_from.shape[0]
    ratio = 0.0
    for i in range(n):
        r = abs(q_to[i] - q_from[i]) / max_step[i]
        if r != r:  # NaN propagates, as np.max
            ratio = r
            break
        ratio = r if r > ratio else ratio
    if ratio <= 1.0:
        for i in range(n):
            out[i] = q_to[i]
        return
    for i in range(n):
        out[i] = q_from[i] + (q_to[i] - q_from[i]) / ratio
