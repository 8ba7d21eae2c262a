"""Compiled kernels of the control tick (numba): one call per tick (:func:`step`).

Importing this module imports numba; nothing else in cosurg imports it at import
time (the controller and the predictor import it when first constructed). Every
kernel is compiled on its first call and cached in ``__pycache__`` (``cache=True``),
so later processes load it instead of compiling.

Numerics, against the NumPy reference forms:

* Potential field (:func:`field_step`, eq. 6-8): the direct form ``p_i - p`` with
  every guard of :class:`~cosurg.planning.potential_field.PotentialField` (eps
  softening, nearest-is-last -> towards the target, no step past the target). The
  path sum runs vectorised (``fastmath`` reassociation only, in
  :func:`_path_sum`), so it differs from ``PotentialField.force`` by rounding
  (~1e-15 relative); the nearest point is the first minimum of the squared
  distances, found on their bit patterns (positive floats order like integers),
  as ``argmin`` does.
* Closest point (:func:`closest`): the first nearest segment, every segment's distance
  in the direct form but blocks of ``SEG_BLOCK`` skipped whose bounding box is
  farther than the best so far (exact), then the exact foot point on it, as
  ``Polyline.closest``.
* LMS (:func:`lms_update`, :func:`lms_predict`): the loops of
  :class:`~cosurg.control.prediction.LMSPredictor` in the same operation order,
  without fastmath: bit-for-bit the former pure-Python arithmetic.

Array layouts. ``geo`` is one (12, N) float64 array per controller: rows 0-2 the
path points x, y, z; rows 3-5 the eq. (8) direction at each point (zero from the
last point's repeats on); rows 6-8 the segments ``p_{j+1} - p_j`` (last column
zero); row 9 ``1 / |d_j|^2`` (0 for zero-length segments); row 10 the arc length
at each point; row 11 scratch; rows 12-17, column b: the bounding box (lo x, y, z,
hi x, y, z) of segments ``SEG_BLOCK * b`` up to ``SEG_BLOCK * (b + 1)``. ``par`` holds
the scalars: a one-element record array of :data:`PARAMS_DTYPE` with named fields (see
:func:`make_params`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

FAR_MM = 1e9  # as cosurg.planning.potential_field.FAR_MM

# Rows of ``geo``.
G_ROWS = 18
G_X, G_DIR, G_SEG, G_INV_DD, G_S, G_BUF, G_BOX = 0, 3, 6, 9, 10, 11, 12
SEG_BLOCK = 16  # segments per bounding box (rows G_BOX..G_BOX + 5)

PARAMS_DTYPE = np.dtype(
    [
        ("k_att1", np.float64),  # eq. (7) target gain [1/mm]
        ("k_att2", np.float64),  # eq. (7) path gain times the point spacing
        ("k_acc", np.float64),  # eq. (8) gain [mm]
        ("step_mm", np.float64),  # autonomy step per period [mm]
        ("eps2_mm2", np.float64),  # softening length squared [mm^2]
        ("tail", np.int64),  # first index of the last point's repeats
        ("target", np.float64, (3,)),  # [mm]
        ("lo", np.float64, (3,)),  # workspace corners [mm]
        ("hi", np.float64, (3,)),
        ("lookahead_mm", np.float64),  # m * step_mm: the planned vector's reach [mm]
        ("mu", np.float64),  # LMS step size
        ("lms_eps", np.float64),  # LMS regularisation [mm^2]
        ("normalised", np.bool_),  # LMS variant flags
        ("increments", np.bool_),
        ("use_lms", np.bool_),  # run the LMS predictor inside the kernel
        ("direction", np.int64),  # w: 0 lookahead, 1 tangent, 2 advance (DIRECTION_ERRORS)
        ("max_step", np.float64),  # rate limit per period [mm]
        ("carry_max", np.float64),  # cap of the rate limit's carry [mm]
        ("arb", np.int64),  # arbitration: 0 none, 1 simple, 2 auto (ARB_*)
        ("alpha_const", np.float64),  # alpha of "simple"
        ("alpha_lo", np.float64),  # clip of alpha in "auto"
        ("alpha_hi", np.float64),
        ("t1", np.float64),  # rule-set thresholds [mm]
        ("t2", np.float64),
        ("lean", np.bool_),  # outcome only: skip what a non-auto policy does not read
    ]
)
"""The kernel's scalar parameters, by name (one record)."""


def make_params(**values: object) -> NDArray[np.void]:
    """A one-element record array of :data:`PARAMS_DTYPE`; unnamed fields are zero."""
    par = np.zeros(1, dtype=PARAMS_DTYPE)
    for name, v in values.items():
        par[0][name] = v
    return par


_jit = njit(cache=True, error_model="numpy", nogil=True)
# The O(N) loops: reassociation lets them vectorise; no contraction, no approximations.
_jit_vector = njit(cache=True, error_model="numpy", nogil=True, fastmath={"reassoc", "nsz"})


def make_geo(points: FloatArray, directions: FloatArray, s_mm: FloatArray) -> FloatArray:
    """The (18, N) ``geo`` array for a path (see the module docstring).

    Args:
        points: (N, 3) path points [mm].
        directions: (N, 3) eq. (8) directions (``PotentialField.directions``).
        s_mm: (N,) arc length at each point [mm].
    """
    n = len(points)
    geo = np.zeros((G_ROWS, n))
    geo[G_X : G_X + 3] = points.T
    geo[G_DIR : G_DIR + 3] = directions.T
    seg = np.diff(points, axis=0)
    geo[G_SEG : G_SEG + 3, : n - 1] = seg.T
    dd = np.einsum("ij,ij->i", seg, seg)
    geo[G_INV_DD, : n - 1] = np.divide(1.0, dd, out=np.zeros_like(dd), where=dd > 0.0)
    geo[G_S] = s_mm
    for b in range(-(-(n - 1) // SEG_BLOCK)):
        box = points[SEG_BLOCK * b : min(SEG_BLOCK * (b + 1), n - 1) + 1]
        geo[G_BOX : G_BOX + 3, b] = box.min(axis=0)
        geo[G_BOX + 3 : G_BOX + 6, b] = box.max(axis=0)
    return geo


# -- reductions ------------------------------------------------------------------------


@_jit_vector
def _path_sum(
    px: float, py: float, pz: float, geo: FloatArray, eps2: float
) -> tuple[float, float, float]:
    """sum_i (p_i - p) / (|p_i - p|^2 + eps^2)^(3/2); the squared distances go to the buffer."""
    xs, ys, zs, buf = geo[G_X], geo[G_X + 1], geo[G_X + 2], geo[G_BUF]
    sx = sy = sz = 0.0
    for i in range(xs.shape[0]):
        dx = xs[i] - px
        dy = ys[i] - py
        dz = zs[i] - pz
        r2 = dx * dx + dy * dy + dz * dz + eps2
        buf[i] = r2
        w = 1.0 / (r2 * math.sqrt(r2))  # eq. (7)
        sx += w * dx
        sy += w * dy
        sz += w * dz
    return sx, sy, sz


@_jit
def _block_closest(
    px: float, py: float, pz: float, geo: FloatArray, b: int, best: float, j_best: int
) -> tuple[float, int]:
    """(squared distance, index) of the first nearest segment of block b to p, or
    ``(best, j_best)`` if none is nearer (an equal one with a smaller index wins)."""
    xs, ys, zs = geo[G_X], geo[G_X + 1], geo[G_X + 2]
    ex, ey, ez = geo[G_SEG], geo[G_SEG + 1], geo[G_SEG + 2]
    inv = geo[G_INV_DD]
    for j in range(SEG_BLOCK * b, min(SEG_BLOCK * (b + 1), xs.shape[0] - 1)):
        rx = px - xs[j]
        ry = py - ys[j]
        rz = pz - zs[j]
        t = (rx * ex[j] + ry * ey[j] + rz * ez[j]) * inv[j]
        t = min(max(t, 0.0), 1.0)
        rx -= t * ex[j]
        ry -= t * ey[j]
        rz -= t * ez[j]
        d2 = rx * rx + ry * ry + rz * rz
        if d2 < best or (d2 == best and j < j_best):
            best, j_best = d2, j
    return best, j_best


@_jit
def _first_min(values: FloatArray) -> int:
    """Index of the first minimum of non-negative floats (their bits order as int64)."""
    bits = values.view(np.int64)
    best = bits[0]
    for i in range(bits.shape[0]):
        b = bits[i]
        best = b if b < best else best
    for i in range(bits.shape[0]):
        if bits[i] == best:
            return i
    return 0


# -- potential field --------------------------------------------------------------------


@_jit
def field_step(
    px: float, py: float, pz: float, geo: FloatArray, par: NDArray[np.void]
) -> tuple[float, float, float]:
    """One potential-field step (eq. 6-8) from a finite p within +-FAR_MM [mm].

    As ``PotentialField.step``: ``step_length_mm`` along F, the target if it is at
    most one step away, p itself if F is zero (or, with absurd gains, not finite).
    """
    p = par[0]
    tar = p.target
    tx, ty, tz = tar[0] - px, tar[1] - py, tar[2] - pz
    h = p.step_mm
    dt2 = tx * tx + ty * ty + tz * tz
    if dt2 <= h * h:
        return tar[0], tar[1], tar[2]
    sx, sy, sz = _path_sum(px, py, pz, geo, p.eps2_mm2)
    n = _first_min(geo[G_BUF])
    acc = p.k_acc / geo[G_BUF, n]  # eq. (8)
    if n < p.tail:
        dx, dy, dz = geo[G_DIR, n], geo[G_DIR + 1, n], geo[G_DIR + 2, n]
    else:  # nearest is the last point: towards the target (more than a step away here)
        dt = math.sqrt(dt2)
        dx, dy, dz = tx / dt, ty / dt, tz / dt
    k1, k2 = p.k_att1, p.k_att2
    fx = k1 * tx + k2 * sx + acc * dx  # eq. (6)-(8)
    fy = k1 * ty + k2 * sy + acc * dy
    fz = k1 * tz + k2 * sz + acc * dz
    norm = math.sqrt(fx * fx + fy * fy + fz * fz)
    if not (0.0 < norm < math.inf):
        return px, py, pz
    f = h / norm
    return px + f * fx, py + f * fy, pz + f * fz


# -- path queries -------------------------------------------------------------------------


@_jit
def closest(
    px: float, py: float, pz: float, geo: FloatArray
) -> tuple[float, float, float, float, int, float]:
    """Closest point of the polyline to a finite p, as ``Polyline.closest``.

    Returns:
        ``(distance_mm, cx, cy, cz, segment, s_mm)``.
    """
    # Exact: the blocks by their box's distance; one farther than the best so far
    # (with a margin far above rounding) cannot hold the first nearest segment.
    n_blk = -(-(geo.shape[1] - 1) // SEG_BLOCK)
    buf = geo[G_BUF]
    first, first_d = 0, np.inf
    for b in range(n_blk):
        ex = max(geo[G_BOX, b] - px, 0.0, px - geo[G_BOX + 3, b])
        ey = max(geo[G_BOX + 1, b] - py, 0.0, py - geo[G_BOX + 4, b])
        ez = max(geo[G_BOX + 2, b] - pz, 0.0, pz - geo[G_BOX + 5, b])
        buf[b] = ex * ex + ey * ey + ez * ez
        if buf[b] < first_d:
            first, first_d = b, buf[b]
    best, j = _block_closest(px, py, pz, geo, first, np.inf, 0)
    for b in range(n_blk):
        if b != first and buf[b] <= best * (1.0 + 1e-9):
            best, j = _block_closest(px, py, pz, geo, b, best, j)
    ax, ay, az = geo[G_X, j], geo[G_X + 1, j], geo[G_X + 2, j]
    dx, dy, dz = geo[G_SEG, j], geo[G_SEG + 1, j], geo[G_SEG + 2, j]
    dd = dx * dx + dy * dy + dz * dz
    t = ((px - ax) * dx + (py - ay) * dy + (pz - az) * dz) / dd if dd > 0.0 else 0.0
    t = 0.0 if t < 0.0 else 1.0 if t > 1.0 else t
    fx, fy, fz = ax + t * dx, ay + t * dy, az + t * dz
    ex, ey, ez = px - fx, py - fy, pz - fz
    dist = math.sqrt(ex * ex + ey * ey + ez * ez)
    return dist, fx, fy, fz, j, geo[G_S, j] + t * math.sqrt(dd)


@_jit
def point_at(s_mm: float, geo: FloatArray) -> tuple[float, float, float]:
    """Point at arc length ``s_mm``, clipped to the path, as ``Polyline.point_at`` [mm]."""
    s = geo[G_S]
    n = s.shape[0]
    if not s_mm > 0.0:
        s_mm = 0.0
    elif s_mm > s[n - 1]:
        s_mm = s[n - 1]
    j = np.searchsorted(s, s_mm, side="right") - 1  # bisect_right
    if j >= n - 1:
        j = n - 2
    seg_len = s[j + 1] - s[j]
    t = (s_mm - s[j]) / seg_len if seg_len > 0.0 else 0.0
    return (
        geo[G_X, j] + t * geo[G_SEG, j],
        geo[G_X + 1, j] + t * geo[G_SEG + 1, j],
        geo[G_X + 2, j] + t * geo[G_SEG + 2, j],
    )


# -- LMS prediction (eq. 10-11) -------------------------------------------------------------


@_jit
def lms_update(
    w: FloatArray,
    x: FloatArray,
    last: FloatArray,
    count: IntArray,
    p0: float,
    p1: float,
    p2: float,
    mu: float,
    eps: float,
    normalised: bool,
    increments: bool,
) -> None:
    """``LMSPredictor.update`` on its state arrays: w, x (3, L), last (3,), count (1,)."""
    taps = w.shape[1]
    if count[0] == 0:
        if not (math.isfinite(p0) and math.isfinite(p1) and math.isfinite(p2)):
            return
        for a in range(3):
            p = p0 if a == 0 else p1 if a == 1 else p2
            last[a] = p
            if not increments:
                for i in range(taps):
                    x[a, i] = p  # warm start: the filter has seen p forever
        count[0] = 1
        return
    for a in range(3):
        p = p0 if a == 0 else p1 if a == 1 else p2
        prev = last[a]
        if not math.isfinite(p):
            p = prev
        u = p - prev if increments else p
        last[a] = p
        u_hat = 0.0
        xx = 0.0
        for i in range(taps):
            u_hat += w[a, i] * x[a, i]  # eq. (10), k = 1
            xx += x[a, i] * x[a, i]
        err = u - u_hat
        step = mu / (eps + xx + u * u) if normalised else 2.0 * mu
        step *= err
        for i in range(taps - 1, 0, -1):
            w[a, i] += step * x[a, i]
            x[a, i] = x[a, i - 1]
        w[a, 0] += step * x[a, 0]
        x[a, 0] = u
    count[0] += 1


@_jit
def lms_predict(
    w: FloatArray,
    x: FloatArray,
    last: FloatArray,
    win: FloatArray,
    increments: bool,
    out: FloatArray,
) -> None:
    """``LMSPredictor.predict_into``: the next m positions into ``out`` (m, 3); ``win`` scratch."""
    taps = w.shape[1]
    for a in range(3):
        for i in range(taps):
            win[a, i] = x[a, i]
    p0, p1, p2 = last[0], last[1], last[2]
    for k in range(out.shape[0]):  # the three axes interleaved, each in its own order
        y0 = y1 = y2 = 0.0
        for i in range(taps):  # eq. (10): earlier predictions stand in for samples
            y0 += w[0, i] * win[0, i]
            y1 += w[1, i] * win[1, i]
            y2 += w[2, i] * win[2, i]
        for i in range(taps - 1, 0, -1):
            win[0, i] = win[0, i - 1]
            win[1, i] = win[1, i - 1]
            win[2, i] = win[2, i - 1]
        win[0, 0], win[1, 0], win[2, 0] = y0, y1, y2
        if increments:
            p0 += y0
            p1 += y1
            p2 += y2
            out[k, 0], out[k, 1], out[k, 2] = p0, p1, p2
        else:
            out[k, 0], out[k, 1], out[k, 2] = y0, y1, y2


# -- the tick ---------------------------------------------------------------------------------


@_jit
def horizon(
    geo: FloatArray,
    par: NDArray[np.void],
    w: FloatArray,
    x: FloatArray,
    last: FloatArray,
    count: IntArray,
    win: FloatArray,
    pred_hand: FloatArray,
    pred_tool: FloatArray,
    vec: FloatArray,
    hx: float,
    hy: float,
    hz: float,
    alpha: float,
    x0: float,
    y0: float,
    z0: float,
) -> tuple[float, float, float, float, float, float, float]:
    """Steps 2-4 of ``SharedController.step`` (see cosurg.control.shared).

    Feeds the LMS predictor the hand h (if ``par[0].use_lms``; otherwise
    ``pred_hand`` already holds the prediction), runs Algorithm 2 from the tool at
    x0 into ``pred_tool`` (m, 3), and writes u_a(1) and the planned vector w into
    rows 1 and 4 of ``vec``. With ``par[0].lean`` and a policy other than "auto", only
    u_a(1) ("simple"; "none" returns zeros and records NaN): ``pred_tool``, w and the
    fuzzy inputs are NaN.

    Returns:
        ``(e_deg, l_mm, d_mm, s_mm, u_ax, u_ay, u_az)``: the fuzzy inputs, the arc
        length of the tool's closest path point, and u_a(1) [deg, mm].
    """
    p = par[0]
    if p.use_lms:
        increments = p.increments
        lms_update(
            w,
            x,
            last,
            count,
            hx,
            hy,
            hz,
            p.mu,
            p.lms_eps,
            p.normalised,
            increments,
        )
        lms_predict(w, x, last, win, increments, pred_hand)
    if p.lean and p.arb != ARB_AUTO:  # only u_a(1) is used: no horizon, no fuzzy inputs
        if p.arb == ARB_NONE:  # alpha = 0: the command adds 0 * u_a(1)
            ua0x = ua0y = ua0z = 0.0
            vec[1, 0], vec[1, 1], vec[1, 2] = np.nan, np.nan, np.nan
        else:
            nx, ny, nz = field_step(x0, y0, z0, geo, par)
            ua0x, ua0y, ua0z = nx - x0, ny - y0, nz - z0
            vec[1, 0], vec[1, 1], vec[1, 2] = ua0x, ua0y, ua0z
        for i in range(pred_tool.shape[0]):
            pred_tool[i, 0], pred_tool[i, 1], pred_tool[i, 2] = np.nan, np.nan, np.nan
        vec[4, 0], vec[4, 1], vec[4, 2] = np.nan, np.nan, np.nan
        return np.nan, np.nan, np.nan, np.nan, ua0x, ua0y, ua0z
    lo, hi = p.lo, p.hi
    lx, ly, lz = lo[0], lo[1], lo[2]
    ux, uy, uz = hi[0], hi[1], hi[2]
    beta = 1.0 - alpha
    px, py, pz = x0, y0, z0
    qx, qy, qz = hx, hy, hz  # previous predicted hand position
    nx, ny, nz = field_step(px, py, pz, geo, par)
    ua0x, ua0y, ua0z = nx - px, ny - py, nz - pz
    vec[1, 0], vec[1, 1], vec[1, 2] = ua0x, ua0y, ua0z
    uax, uay, uaz = ua0x, ua0y, ua0z
    for i in range(pred_tool.shape[0]):
        if i and alpha != 0.0:  # at alpha = 0, eq. (9) adds 0 * u_a: no field step needed
            nx, ny, nz = field_step(px, py, pz, geo, par)
            uax, uay, uaz = nx - px, ny - py, nz - pz
        nhx, nhy, nhz = pred_hand[i, 0], pred_hand[i, 1], pred_hand[i, 2]
        if not (-FAR_MM <= nhx <= FAR_MM and -FAR_MM <= nhy <= FAR_MM and -FAR_MM <= nhz <= FAR_MM):
            nhx, nhy, nhz = qx, qy, qz  # a non-finite (or absurd) prediction: no motion
        # eq. (9), then robot.step: move and clip to the workspace
        px += alpha * uax + beta * (nhx - qx)
        py += alpha * uay + beta * (nhy - qy)
        pz += alpha * uaz + beta * (nhz - qz)
        px = lx if px < lx else ux if px > ux else px
        py = ly if py < ly else uy if py > uy else py
        pz = lz if pz < lz else uz if pz > uz else pz
        qx, qy, qz = nhx, nhy, nhz
        pred_tool[i, 0], pred_tool[i, 1], pred_tool[i, 2] = px, py, pz
    # fuzzy inputs
    d, fx, fy, fz, j, s = closest(x0, y0, z0, geo)
    if p.direction == 1:  # the path's tangent at the closest point
        wx, wy, wz = geo[G_SEG, j], geo[G_SEG + 1, j], geo[G_SEG + 2, j]
    else:
        cx, cy, cz = point_at(s + p.lookahead_mm, geo)
        if p.direction == 2:  # the path's own advance over the horizon
            wx, wy, wz = cx - fx, cy - fy, cz - fz
        else:  # from the tool to the path point m autonomy steps ahead
            wx, wy, wz = cx - x0, cy - y0, cz - z0
    vec[4, 0], vec[4, 1], vec[4, 2] = wx, wy, wz
    vx, vy, vz = px - x0, py - y0, pz - z0
    l = math.sqrt(vx * vx + vy * vy + vz * vz)
    wn = math.sqrt(wx * wx + wy * wy + wz * wz)
    e = 0.0
    if l > 1e-12 and wn > 1e-12:
        ax, ay, az = vy * wz - vz * wy, vz * wx - vx * wz, vx * wy - vy * wx
        cross = math.sqrt(ax * ax + ay * ay + az * az)
        e = math.degrees(math.atan2(cross, vx * wx + vy * wy + vz * wz))
    return e, l, d, s, ua0x, ua0y, ua0z


# -- arbitration (cosurg.control.arbitration, cosurg.control.fuzzy) -----------------------------

ARB_NONE, ARB_SIMPLE, ARB_AUTO = 0, 1, 2
"""``par.arb`` of the built-in policies (their names' order in ``ARBITRATIONS``)."""

# Header row of ``fz``: the scalar terms, rules and universes of a MamdaniEngine.
F_E, F_L, F_RULES, F_E_RANGE, F_L_RANGE, F_OUT_RANGE, F_HEADER = 0, 15, 30, 57, 59, 61, 63


def fuzzy_tables(engine: object) -> FloatArray:
    """The (1 + n_tables, W) array of a :class:`~cosurg.control.fuzzy.MamdaniEngine`.

    Row 0: the direction and step terms (a, b, c, 1/(b-a), 1/(c-b)) x 3 each, Table I's
    27 output-term indices, the three universes. Rows 1..: one subset table each:
    members (3), peak, the number K of inner heights, the K heights, then (K + 1)
    area rows (3) and (K + 1) moment rows (4). The same floats as the engine's scalar
    path (``delta_alpha_scalar``), which :func:`delta_alpha` evaluates in its order.
    """
    e = engine  # the engine's precomputed scalar tables (same package)
    tabs = e._scalar_tables  # type: ignore[attr-defined]
    k_max = max((len(t[4]) for t in tabs), default=0)
    width = max(F_HEADER, 5 + k_max + 7 * (k_max + 1))
    fz = np.zeros((1 + len(tabs), width))
    head = [v for t in e._e_terms for v in t] + [v for t in e._l_terms for v in t]  # type: ignore[attr-defined]
    head += [float(o) for rules in e._rules for o in rules]  # type: ignore[attr-defined]
    head += [*e._e_range, *e._l_range, *e._out_range]  # type: ignore[attr-defined]
    fz[0, :F_HEADER] = head
    for r, (i0, i1, i2, peak, inner, area, moment) in enumerate(tabs, start=1):
        k = len(inner)
        row = [i0, i1, i2, peak, k, *inner]
        row += [v for a in area for v in a]
        row += [v for m in moment for v in m]
        fz[r, : len(row)] = row
    return fz


@_jit
def _memberships(x: float, fz: FloatArray, o: int) -> tuple[float, float, float]:
    m0 = m1 = m2 = 0.0
    for t in range(3):
        b = o + 5 * t
        a, p, c, inv_ab, inv_bc = fz[0, b], fz[0, b + 1], fz[0, b + 2], fz[0, b + 3], fz[0, b + 4]
        if x < a or x > c:
            m = 0.0
        elif x < p:
            m = (x - a) * inv_ab
        elif x > p:
            m = (c - x) * inv_bc
        else:
            m = 1.0  # the peak, or a vertical edge
        if t == 0:
            m0 = m
        elif t == 1:
            m1 = m
        else:
            m2 = m
    return m0, m1, m2


@_jit
def _universe(x: float, lo: float, hi: float) -> float:
    """Clip to the universe; NaN is its upper end (the worst case)."""
    if x != x:
        return hi
    return lo if x < lo else hi if x > hi else x


@_jit
def _pick(i: float, c0: float, c1: float, c2: float) -> float:
    return c0 if i == 0.0 else c1 if i == 1.0 else c2


@_jit
def delta_alpha(e_deg: float, l_mm: float, rule_index: int, fz: FloatArray) -> float:
    """``MamdaniEngine.delta_alpha_scalar`` on the tables of :func:`fuzzy_tables`."""
    e_deg = _universe(e_deg, fz[0, F_E_RANGE], fz[0, F_E_RANGE + 1])
    l_mm = _universe(l_mm, fz[0, F_L_RANGE], fz[0, F_L_RANGE + 1])
    me = _memberships(e_deg, fz, F_E)
    ml = _memberships(l_mm, fz, F_L)
    c0 = c1 = c2 = 0.0  # clip level of each output term
    r0 = F_RULES + 9 * rule_index
    for i in range(3):
        mli = ml[i]
        if mli > 0.0:
            for j in range(3):
                f = me[j]
                if f > 0.0:
                    if mli < f:
                        f = mli  # min AND; clipping implication
                    o = int(fz[0, r0 + 3 * i + j])
                    if o == 0:  # max aggregation
                        c0 = f if f > c0 else c0
                    elif o == 1:
                        c1 = f if f > c1 else c1
                    else:
                        c2 = f if f > c2 else c2
    den = num = 0.0
    for r in range(1, fz.shape[0]):
        row = fz[r]
        s = min(_pick(row[0], c0, c1, c2), _pick(row[1], c0, c1, c2), _pick(row[2], c0, c1, c2))
        if s <= 0.0:
            continue
        if s > row[3]:
            s = row[3]
        k = int(row[4])
        p = 0
        for h in range(k):
            if s > row[5 + h]:
                p += 1
        a = 5 + k + 3 * p
        b = 5 + k + 3 * (k + 1) + 4 * p
        den += row[a] + s * (row[a + 1] + s * row[a + 2])
        num += row[b] + s * (row[b + 1] + s * (row[b + 2] + s * row[b + 3]))
    lo, hi = fz[0, F_OUT_RANGE], fz[0, F_OUT_RANGE + 1]
    if den <= 0.0:
        return 0.5 * (lo + hi)  # no rule fires (only with non-covering custom triangles)
    y = num / den
    return lo if y < lo else hi if y > hi else y


@_jit
def _clip_alpha(alpha: float, lo: float, hi: float) -> float:
    if not alpha >= lo:  # also NaN
        return lo
    return hi if alpha > hi else alpha


@_jit
def arbitrate(
    par: NDArray[np.void], fz: FloatArray, alpha: float, e: float, l: float, d: float
) -> tuple[float, int]:
    """The built-in policies' ``update``: (new alpha, rule index; -1 unless "auto")."""
    p = par[0]
    if p.arb == ARB_NONE:
        return 0.0, -1
    if p.arb == ARB_SIMPLE:
        return p.alpha_const, -1
    # Rule switching of Sec. III-B (NaN: far).
    if d <= p.t1:
        r = 0
    elif d <= p.t2:
        r = 1
    else:
        r = 2
    da = delta_alpha(e, l, r, fz)
    if da != da:
        da = 0.0
    lo, hi = p.alpha_lo, p.alpha_hi
    return _clip_alpha(_clip_alpha(alpha, lo, hi) + da, lo, hi), r


# -- the rest of the tick (cosurg.control.shared, steps 1, 5, 6) ---------------------------------

# Controller state ``cs``: tool x_k, last hand, carry, alpha, e, l, d, s, rule index.
C_X, C_H, C_K, C_ALPHA, C_E, C_L, C_D, C_S, C_RULE = 0, 3, 6, 9, 10, 11, 12, 13, 14
C_SIZE = 15


@_jit
def _finite(v: float, fallback: float) -> float:
    """v, NaN replaced by the fallback, clipped to +-FAR_MM."""
    if -FAR_MM <= v <= FAR_MM:
        return v
    if v != v:
        return fallback
    return FAR_MM if v > 0.0 else -FAR_MM


@_jit
def hand_input(cs: FloatArray, hx: float, hy: float, hz: float) -> tuple[float, ...]:
    """Step 1: the cleaned hand (3) and u_h (3); the hand becomes the last one."""
    px, py, pz = cs[C_H], cs[C_H + 1], cs[C_H + 2]
    hx, hy, hz = _finite(hx, px), _finite(hy, py), _finite(hz, pz)
    cs[C_H], cs[C_H + 1], cs[C_H + 2] = hx, hy, hz
    return hx, hy, hz, hx - px, hy - py, hz - pz


@_jit
def command(
    par: NDArray[np.void], cs: FloatArray, vec: FloatArray, alpha: float,
    uhx: float, uhy: float, uhz: float, uax: float, uay: float, uaz: float,
) -> None:  # fmt: skip
    """Step 6: eq. (9) with the rate limit and its carry, the workspace clip; new tool in cs."""
    p = par[0]
    lo, hi = p.lo, p.hi
    x0, y0, z0 = cs[C_X], cs[C_X + 1], cs[C_X + 2]
    beta = 1.0 - alpha
    kx, ky, kz = cs[C_K], cs[C_K + 1], cs[C_K + 2]
    ux = alpha * uax + beta * uhx + kx
    uy = alpha * uay + beta * uhy + ky
    uz = alpha * uaz + beta * uhz + kz
    norm = math.sqrt(ux * ux + uy * uy + uz * uz)
    max_step = p.max_step
    if norm > max_step:
        f = max_step / norm
        mx, my, mz = ux * f, uy * f, uz * f
        kx, ky, kz = ux - mx, uy - my, uz - mz
        kn = norm - max_step
        if kn > p.carry_max:
            f = p.carry_max / kn
            kx, ky, kz = kx * f, ky * f, kz * f
    else:
        mx, my, mz = ux, uy, uz
        kx = ky = kz = 0.0
    tx, ty, tz = x0 + mx, y0 + my, z0 + mz
    # clip to the workspace (NaN -> lower corner, never reached)
    x = lo[0] if not tx >= lo[0] else hi[0] if tx > hi[0] else tx
    y = lo[1] if not ty >= lo[1] else hi[1] if ty > hi[1] else ty
    z = lo[2] if not tz >= lo[2] else hi[2] if tz > hi[2] else tz
    if (x != tx or y != ty or z != tz) and (kx != 0.0 or ky != 0.0 or kz != 0.0):
        # drop the parts of the carry that push into a wall the tool is on
        kx = 0.0 if (x >= hi[0] and kx > 0.0) or (x <= lo[0] and kx < 0.0) else kx
        ky = 0.0 if (y >= hi[1] and ky > 0.0) or (y <= lo[1] and ky < 0.0) else ky
        kz = 0.0 if (z >= hi[2] and kz > 0.0) or (z <= lo[2] and kz < 0.0) else kz
    cs[C_K], cs[C_K + 1], cs[C_K + 2] = kx, ky, kz
    cs[C_X], cs[C_X + 1], cs[C_X + 2] = x, y, z
    cs[C_ALPHA] = alpha
    vec[0, 0], vec[0, 1], vec[0, 2] = x, y, z
    vec[2, 0], vec[2, 1], vec[2, 2] = uhx, uhy, uhz
    vec[3, 0], vec[3, 1], vec[3, 2] = x - x0, y - y0, z - z0


@_jit
def step(
    geo: FloatArray, par: NDArray[np.void], w: FloatArray, x: FloatArray, last: FloatArray,
    count: IntArray, win: FloatArray, pred_hand: FloatArray, pred_tool: FloatArray,
    vec: FloatArray, fz: FloatArray, cs: FloatArray, hx: float, hy: float, hz: float,
) -> None:  # fmt: skip
    """``SharedController.step`` with a built-in arbitration: steps 1-6, state in ``cs``."""
    hx, hy, hz, uhx, uhy, uhz = hand_input(cs, hx, hy, hz)
    x0, y0, z0 = cs[C_X], cs[C_X + 1], cs[C_X + 2]
    e, l, d, s, uax, uay, uaz = horizon(
        geo, par, w, x, last, count, win, pred_hand, pred_tool, vec, hx, hy, hz,
        cs[C_ALPHA], x0, y0, z0,
    )  # fmt: skip
    alpha, rule = arbitrate(par, fz, cs[C_ALPHA], e, l, d)
    command(par, cs, vec, alpha, uhx, uhy, uhz, uax, uay, uaz)
    cs[C_E], cs[C_L], cs[C_D], cs[C_S], cs[C_RULE] = e, l, d, s, rule
