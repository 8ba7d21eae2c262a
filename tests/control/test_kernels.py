"""Compiled tick kernels against the NumPy reference forms and a pure-Python LMS."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from cosurg.control import _kernels as K
from cosurg.control.arbitration import ArbitrationConfig, make_arbitration
from cosurg.control.fuzzy import FuzzyConfig, MamdaniEngine
from cosurg.control.prediction import LMSConfig, LMSPredictor
from cosurg.control.shared import SharedControlConfig, SharedController
from cosurg.planning.potential_field import PotentialField


@pytest.fixture(scope="module")
def awkward(helix) -> SharedController:
    """A helix with a repeated point inside and a repeated end (zero-length segments)."""
    pts = helix(300)
    pts = np.insert(pts, 30, pts[30], axis=0)
    pts = np.vstack([pts, pts[-1], pts[-1]])
    return SharedController(PotentialField(pts))


def probes(pts: np.ndarray, target: np.ndarray, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = pts[rng.integers(0, len(pts), 300)] + rng.normal(scale=3.0, size=(300, 3))
    special = [
        pts[10],  # on a point
        pts[30],  # on a repeated point
        pts[-1] + [0.3, 0.0, 0.0],  # nearest is the (repeated) last point
        pts[-1] + 5.0 * (pts[-1] - pts[-6]),  # beyond the end
        target + [0.1, -0.15, 0.05],  # within one step of the target: snaps to it
        target,
        [1e9, -1e9, 1e9],  # as far as a finite input is clipped to
    ]
    return np.vstack([q, pts[rng.integers(0, len(pts), 40)], special])


def test_field_step_matches_potential_field_step(awkward: SharedController) -> None:
    pf = awkward.field
    q = probes(pf.path.points, pf.target, seed=1)
    ref = pf.step(q)
    for p, r in zip(q, ref, strict=True):
        np.testing.assert_allclose(K.field_step(*p, awkward._geo, awkward._par), r, atol=1e-9)


def test_field_step_target_snap_is_exact(awkward: SharedController) -> None:
    pf = awkward.field
    out = K.field_step(*(pf.target + [0.1, 0.0, 0.0]), awkward._geo, awkward._par)
    assert out == tuple(pf.target.tolist())


def test_closest_and_point_at_match_path(awkward: SharedController) -> None:
    path = awkward.path
    q = probes(path.points, awkward.field.target, seed=2)[:-1]
    c = path.closest(q)
    for i, p in enumerate(q):
        d, cx, cy, cz, j, s = K.closest(*p, awkward._geo)
        assert d == pytest.approx(float(c.distance_mm[i]), abs=1e-9)
        np.testing.assert_allclose([cx, cy, cz], c.point[i], atol=1e-9)
        assert s == pytest.approx(float(c.s_mm[i]), abs=1e-9)
    s = np.r_[-1.0, 0.0, path.s_mm[[1, 30, 31, -3, -1]], path.length_mm + 1.0]
    s = np.r_[s, np.random.default_rng(3).uniform(0.0, path.length_mm, 50)]
    for si, ref in zip(s, path.point_at(s), strict=True):
        np.testing.assert_allclose(K.point_at(float(si), awkward._geo), ref, atol=1e-9)


@pytest.mark.parametrize("n", [2, 3, 16, 17, 33, 401])
def test_closest_is_the_first_nearest_segment_of_a_full_scan(n: int) -> None:
    """The box pruning is exact: the same first nearest segment as scanning all of them,
    on vertices (adjacent segments tie) and on repeated points (zero-length segments)."""
    rng = np.random.default_rng(n)
    pts = np.cumsum(rng.normal(scale=0.3, size=(n, 3)), axis=0)
    pts = np.insert(pts, n // 2, pts[n // 2], axis=0)
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    geo = K.make_geo(pts, np.zeros_like(pts), s)
    a, ab = pts[:-1], np.diff(pts, axis=0)
    dd = np.einsum("ij,ij->i", ab, ab)
    inv = np.divide(1.0, dd, out=np.zeros_like(dd), where=dd > 0.0)
    q = np.vstack([pts, pts[rng.integers(0, len(pts), 200)] + rng.normal(size=(200, 3))])
    for p in q:
        r = p - a
        t = np.clip(np.einsum("ij,ij->i", r, ab) * inv, 0.0, 1.0)
        d2 = np.einsum("ij,ij->i", r - t[:, None] * ab, r - t[:, None] * ab)
        j_ref = int(np.flatnonzero(d2 <= d2.min() * (1 + 1e-12))[0])
        d, *_, j, _ = K.closest(*p, geo)
        assert d == pytest.approx(math.sqrt(d2.min()), rel=1e-12, abs=1e-12)
        assert j == j_ref or d2[j] == pytest.approx(d2[j_ref], rel=1e-12, abs=1e-24)


class PythonLMS:
    """The predictor's equations as plain Python float loops (the former implementation)."""

    def __init__(self, taps: int, mu: float, eps: float, variant: str) -> None:
        self.taps, self.mu, self.eps = taps, mu, eps
        self.norm, self.inc = variant != "plain", variant == "increment_nlms"
        self.w = [[1.0 / taps] * taps for _ in range(3)]
        self.x = [[0.0] * taps for _ in range(3)]
        self.last = [0.0] * 3
        self.n = 0

    def update(self, p: list[float]) -> None:
        if self.n == 0:
            if all(np.isfinite(p)):
                self.last = list(p)
                self.x = [[v] * self.taps for v in p] if not self.inc else self.x
                self.n = 1
            return
        for a in range(3):
            v = p[a] if np.isfinite(p[a]) else self.last[a]
            u = v - self.last[a] if self.inc else v
            self.last[a] = v
            w, x = self.w[a], self.x[a]
            u_hat = xx = 0.0
            for i in range(self.taps):
                u_hat += w[i] * x[i]
                xx += x[i] * x[i]
            step = self.mu / (self.eps + xx + u * u) if self.norm else 2.0 * self.mu
            step *= u - u_hat
            for i in range(self.taps):
                w[i] += step * x[i]
            x.insert(0, u)
            x.pop()
        self.n += 1

    def predict(self, m: int) -> np.ndarray:
        out = np.empty((m, 3))
        for a in range(3):
            win, p = list(self.x[a]), self.last[a]
            for k in range(m):
                y = 0.0
                for i in range(self.taps):
                    y += self.w[a][i] * win[i]
                win.insert(0, y)
                win.pop()
                p += y
                out[k, a] = p if self.inc else y
        return out


@pytest.mark.parametrize("variant", ["plain", "nlms", "increment_nlms"])
def test_lms_kernels_are_bit_identical_to_python_floats(variant: str) -> None:
    rng = np.random.default_rng(4)
    P = np.cumsum(rng.normal(scale=0.3, size=(400, 3)), axis=0) + [255.0, -15.0, 370.0]
    P[100, 0], P[101] = np.nan, np.inf
    P[200:] += [10.0, 0.0, 0.0]
    ours = LMSPredictor(LMSConfig(taps=5, variant=variant))  # type: ignore[arg-type]
    ref = PythonLMS(5, ours.mu, ours.eps, variant)
    for p in [[np.nan, 0.0, 0.0], *P.tolist()]:
        ours.update(p)
        ref.update(p)
        if ref.n:
            np.testing.assert_array_equal(ours.predict(7), ref.predict(7))
    np.testing.assert_array_equal(ours.weights, np.array(ref.w))
    assert ours.n_samples == ref.n


def test_importing_cosurg_does_not_import_numba() -> None:
    code = (
        "import sys, cosurg, cosurg.control, cosurg.control.shared, cosurg.planning; "
        "assert 'numba' not in sys.modules, 'numba imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize(
    "fuzzy",
    [
        FuzzyConfig(),
        # vertical edges and non-covering terms: "no rule fires" and clipped pieces
        FuzzyConfig(
            direction_deg=((0.0, 0.0, 40.0), (30.0, 60.0, 90.0), (100.0, 180.0, 180.0)),
            step_mm=((0.0, 0.0, 1.0), (0.5, 1.0, 2.0), (2.5, 5.0, 5.0)),
        ),
    ],
)
def test_compiled_fuzzy_inference_is_the_scalar_engine_bit_for_bit(fuzzy):
    eng = MamdaniEngine(fuzzy)
    fz = K.fuzzy_tables(eng)
    rng = np.random.default_rng(4)
    es = np.r_[rng.uniform(-20, 200, 300), 0.0, 45.0, 90.0, 180.0, np.nan, np.inf, -np.inf]
    ls = np.r_[rng.uniform(-1, 6, 300), 0.0, 0.5, 1.0, 5.0, np.nan, -np.inf, np.inf]
    for r in range(3):
        for e, l in zip(es, ls, strict=True):
            assert K.delta_alpha(e, l, r, fz) == eng.delta_alpha_scalar(e, l, r), (e, l, r)


@pytest.mark.parametrize("mode", ["none", "simple", "auto"])
def test_compiled_arbitration_is_the_policy(mode):
    arb = ArbitrationConfig(mode=mode, alpha=0.3, alpha_min=0.1, alpha_max=0.9)
    sc = SharedController(PotentialField(np.c_[np.arange(50.0), np.zeros(50), np.zeros(50)]),
                          SharedControlConfig(arbitration=arb))  # fmt: skip
    policy = make_arbitration(arb)
    rng = np.random.default_rng(2)
    for alpha, e, l, d in rng.uniform([-0.2, 0, 0, 0], [1.2, 180, 3, 1], size=(200, 4)):
        assert K.arbitrate(sc._par, sc._fz, alpha, e, l, d) == (
            policy.update(alpha, e, l, d),
            policy.rule_index,
        )
    assert K.arbitrate(sc._par, sc._fz, 0.5, np.nan, np.nan, np.nan)[0] == policy.update(
        0.5, np.nan, np.nan, np.nan
    )
