"""Generated demonstrations of known shape: helices, spirals, U-turns, zig-zags, random curves.

For checking an LfD pipeline on routes that are not the shortest one. Every
shape is a smooth curve inside the default 100 x 100 x 70 mm workspace, sampled
every 0.1 mm and timed at 20 mm/s, with a known length-to-distance ratio
(``length / |target - start|``). Parts of one curve that are far apart along it
stay at least ``MIN_GAP_MM`` apart in space, so a grid of 22^3 cells can tell
them apart (see :mod:`cosurg.lfd.irl` for why that matters).

    >>> from cosurg.demos.shapes import family, ratio
    >>> demos = family("helix")            # {name: Demonstration}
    >>> {n: round(ratio(d), 1) for n, d in demos.items()}  # doctest: +SKIP
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosurg.demos.demonstration import Demonstration

FloatArray = NDArray[np.float64]

SPACING_MM = 0.1
SPEED_MM_S = 20.0
MIN_GAP_MM = 12.0
CENTRE_MM = (50.0, 50.0, 35.0)
FAMILIES = ("helix", "spiral", "uturn", "zigzag", "random")


def _demo(p: FloatArray, name: str) -> Demonstration:
    """Resample a dense curve at SPACING_MM of arc length and time it at SPEED_MM_S."""
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
    n = max(2, int(np.ceil(s[-1] / SPACING_MM)) + 1)
    si = np.linspace(0.0, s[-1], n)
    q = np.stack([np.interp(si, s, p[:, i]) for i in range(3)], axis=1)
    return Demonstration(si / SPEED_MM_S, q, name=name)


def ratio(demo: Demonstration) -> float:
    """Length / start-to-target distance of a demonstration."""
    return demo.length_mm / float(np.linalg.norm(demo.target - demo.start))


def helix(turns: float, radius_mm: float = 20.0, pitch_mm: float = 22.0) -> Demonstration:
    """A helix about the workspace's vertical centre line, rising ``pitch_mm`` per turn."""
    u = np.linspace(0.0, turns * 2 * np.pi, 4000)
    c = np.asarray(CENTRE_MM)
    z0 = c[2] - turns * pitch_mm / 2
    p = np.stack(
        [
            c[0] + radius_mm * np.cos(u),
            c[1] + radius_mm * np.sin(u),
            z0 + pitch_mm * u / (2 * np.pi),
        ],
        axis=1,
    )
    return _demo(p, f"helix {turns:g} turns")


def spiral(
    turns: float, r0_mm: float = 8.0, gap_mm: float = 14.0, rise_mm: float = 10.0
) -> Demonstration:
    """An Archimedean spiral out from ``r0_mm``, ``gap_mm`` between turns, rising ``rise_mm``."""
    u = np.linspace(0.0, turns * 2 * np.pi, 4000)
    r = r0_mm + gap_mm * u / (2 * np.pi)
    c = np.asarray(CENTRE_MM)
    p = np.stack(
        [c[0] + r * np.cos(u), c[1] + r * np.sin(u), c[2] - rise_mm / 2 + rise_mm * u / u[-1]],
        axis=1,
    )
    return _demo(p, f"spiral {turns:g} turns")


def uturn(leg_mm: float, gap_mm: float = 16.0) -> Demonstration:
    """Out along +x for ``leg_mm``, a half circle, back along -x, ``gap_mm`` apart."""
    c = np.asarray(CENTRE_MM)
    x0 = c[0] - leg_mm / 2
    y0, y1 = c[1] - gap_mm / 2, c[1] + gap_mm / 2
    out = np.stack([np.linspace(x0, x0 + leg_mm, 400), np.full(400, y0)], axis=1)
    u = np.linspace(-np.pi / 2, np.pi / 2, 400)
    arc = np.stack([x0 + leg_mm + gap_mm / 2 * np.cos(u), c[1] + gap_mm / 2 * np.sin(u)], axis=1)
    back = np.stack([np.linspace(x0 + leg_mm, x0, 400), np.full(400, y1)], axis=1)
    xy = np.vstack([out, arc[1:], back[1:]])
    z = np.linspace(c[2] - 4.0, c[2] + 4.0, len(xy))
    return _demo(np.column_stack([xy, z]), f"U-turn {leg_mm:g} mm legs")


def zigzag(n_teeth: int, amplitude_mm: float = 20.0, length_mm: float = 80.0) -> Demonstration:
    """A rounded zig-zag along x: ``n_teeth`` sine half-waves of ``amplitude_mm`` across y."""
    c = np.asarray(CENTRE_MM)
    x = np.linspace(c[0] - length_mm / 2, c[0] + length_mm / 2, 4000)
    u = (x - x[0]) / length_mm * n_teeth * np.pi
    y = c[1] + amplitude_mm * np.sin(u)
    z = np.full_like(x, c[2]) + 5.0 * np.sin(u / n_teeth)
    return _demo(np.stack([x, y, z], axis=1), f"zig-zag {n_teeth} teeth")


def random_curve(target_ratio: float, seed: int = 0, n_tries: int = 200) -> Demonstration:
    """A random smooth curve (low-order Fourier series) with a length ratio near ``target_ratio``.

    Tries seeded candidates and keeps the first whose ratio is within 10 % of the
    target, that stays inside the workspace with a 5 mm margin, and whose parts
    that are far apart along it keep ``MIN_GAP_MM`` apart.
    """
    rng = np.random.default_rng(seed)
    lo, hi = np.array([5.0, 5.0, 5.0]), np.array([95.0, 95.0, 65.0])
    u = np.linspace(0.0, 1.0, 1500)
    for _ in range(n_tries):
        k = np.arange(1, 4)
        a = rng.normal(0, 1, (3, 3)) / k
        b = rng.normal(0, 1, (3, 3)) / k
        p = np.sin(np.pi * np.outer(u, k)) @ a.T + np.cos(np.pi * np.outer(u, k)) @ b.T
        p -= p.mean(axis=0)
        length = np.linalg.norm(np.diff(p, axis=0), axis=1).sum()
        dist = np.linalg.norm(p[-1] - p[0])
        if dist <= 0:
            continue
        if abs(length / dist - target_ratio) > 0.1 * target_ratio:
            continue
        span = p.max(axis=0) - p.min(axis=0)
        scale = float(np.min((hi - lo) / np.maximum(span, 1e-9)))
        scale = min(scale, 120.0 / length)  # keep it human-sized: at most 120 mm long
        q = (p - p.min(axis=0)) * scale
        q += lo + ((hi - lo) - (q.max(axis=0))) / 2
        if min_gap_mm(q) < MIN_GAP_MM or dist * scale < 6.0:
            continue
        return _demo(q, f"random ratio {target_ratio:g} seed {seed}")
    raise ValueError(f"no random curve with ratio {target_ratio} in {n_tries} tries (seed {seed})")


def min_gap_mm(p: FloatArray, along_mm: float = 30.0) -> float:
    """Smallest distance between points of a curve more than ``along_mm`` apart along it."""
    q = p[:: max(1, len(p) // 600)]
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(q, axis=0), axis=1))]
    d = np.linalg.norm(q[:, None] - q[None], axis=-1)
    far = np.abs(s[:, None] - s[None]) > along_mm
    return float(d[far].min()) if far.any() else float("inf")


def approach(demo: Demonstration, start_mm: ArrayLike, join_mm: float) -> Demonstration:
    """Another demonstration of the same task from another start: a straight line from
    ``start_mm`` to the point ``join_mm`` along ``demo``, then ``demo`` to its end.

    For several demonstrations with different starts (``cosurg learn --joint``).
    """
    p = demo.positions
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
    k = int(np.searchsorted(s, join_mm))
    start = np.asarray(start_mm, dtype=np.float64)
    line = np.linspace(start, p[k], 200)
    return _demo(np.vstack([line, p[k + 1 :]]), f"{demo.name} from {np.round(start, 1).tolist()}")


def joint(
    demo: Demonstration, n_demos: int = 3, seed: int = 0, n_tries: int = 2000
) -> list[Demonstration]:
    """``demo`` and ``n_demos - 1`` :func:`approach` es of the same task from other starts.

    Each start lies 10-25 mm from ``demo``'s start in a random (seeded) direction,
    5 mm inside the workspace, and joins ``demo`` 10-30 mm along it. Its straight
    line keeps ``MIN_GAP_MM`` from ``demo`` and the other lines, except in a cone of
    45 degrees about its join point (a point ``t`` mm from the join keeps at least
    ``0.7 t``): the routes meet at a junction, they do not run one cell apart (see
    :mod:`cosurg.lfd.irl`, failure mode 3). For ``cosurg learn --joint``.
    """
    rng = np.random.default_rng(seed)
    p = demo.positions
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
    lo, hi = np.array([5.0, 5.0, 5.0]), np.array([95.0, 95.0, 65.0])
    out, route = [demo], p[::10]
    for _ in range(n_tries):
        if len(out) == n_demos:
            return out
        v = rng.normal(size=3)
        start = demo.start + rng.uniform(10.0, 25.0) * v / np.linalg.norm(v)
        join = float(rng.uniform(10.0, 30.0))
        if np.any(start < lo) or np.any(start > hi):
            continue
        end = p[int(np.searchsorted(s, join))]
        line = np.linspace(start, end, 60)
        t = np.linalg.norm(line - end, axis=1)
        gap = np.linalg.norm(line[:, None] - route[None], axis=-1).min(axis=1)
        if np.any(gap < np.minimum(MIN_GAP_MM, 0.7 * t)):
            continue
        out.append(approach(demo, start, join))
        route = np.vstack([route, line])
    raise ValueError(f"no {n_demos} starts for {demo.name} in {n_tries} tries (seed {seed})")


def family(name: str) -> dict[str, Demonstration]:
    """The generated demonstrations of one family, with rising length ratios."""
    if name == "helix":
        shapes = [helix(t) for t in (0.5, 1.0, 1.25, 1.5, 2.0)]
    elif name == "spiral":
        shapes = [spiral(t) for t in (0.75, 1.0, 1.5)]
    elif name == "uturn":
        shapes = [uturn(leg) for leg in (10.0, 25.0, 40.0, 55.0)]
    elif name == "zigzag":
        shapes = [zigzag(n) for n in (2, 3, 4, 5)]
    elif name == "random":
        shapes = [random_curve(r, seed=i) for i, r in enumerate((1.5, 2.0, 3.0, 4.0, 5.0, 6.0))]
    else:
        raise ValueError(f"family: {name!r}; expected one of {FAMILIES}")
    return {d.name: d for d in shapes}
