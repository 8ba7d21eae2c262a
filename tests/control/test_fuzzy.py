"""Fuzzy dominance modulation: hand-computed centroids, Table I, scikit-fuzzy, properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from cosurg.control.fuzzy import (
    RULE_SETS,
    FuzzyConfig,
    delta_alpha,
    engine,
    rule_set_for_distance,
    skfuzzy_reference,
)
from cosurg.errors import ConfigError

ENGINE = engine()


def _linear_moments(a: float, b: float, fa: float, fb: float) -> tuple[float, float]:
    """Area and first moment of the linear piece from (a, fa) to (b, fb)."""
    area = (b - a) * (fa + fb) / 2.0
    moment = (b - a) / 6.0 * (a * (2 * fa + fb) + b * (fa + 2 * fb))
    return area, moment


def _centroid(pieces: list[tuple[float, float, float, float]]) -> float:
    area = moment = 0.0
    for piece in pieces:
        da, dm = _linear_moments(*piece)
        area += da
        moment += dm
    return moment / area


def _both(e: float, l: float, rules: str) -> tuple[float, float]:
    """Vectorised and scalar answers, checked to agree."""
    vec = float(delta_alpha(e, l, rules))  # type: ignore[arg-type]
    sca = ENGINE.delta_alpha_scalar(e, l, RULE_SETS.index(rules))
    assert sca == pytest.approx(vec, abs=1e-15)
    return vec, sca


def test_membership_values_by_hand() -> None:
    cfg = FuzzyConfig()
    from cosurg.control.fuzzy import _tri_mu

    e = np.array([0.0, 45.0, 90.0, 135.0, 180.0])
    expect_e = [[1, 0.5, 0, 0, 0], [0, 0.5, 1, 0.5, 0], [0, 0, 0, 0.5, 1]]
    for tri, expect in zip(cfg.direction_deg, expect_e, strict=True):
        np.testing.assert_allclose(_tri_mu(e, tri), expect, atol=1e-15)
    l = np.array([0.0, 0.625, 2.5, 3.75, 5.0])
    expect_l = [[1, 0.75, 0, 0, 0], [0, 0.25, 1, 0.5, 0], [0, 0, 0, 0.5, 1]]
    for tri, expect in zip(cfg.step_mm, expect_l, strict=True):
        np.testing.assert_allclose(_tri_mu(l, tri), expect, atol=1e-15)


def test_single_rule_centroids_follow_table_i() -> None:
    # At the 9 vertex pairs exactly one rule fires, fully: Delta alpha is the
    # centroid of its consequent triangle. NA = tri(-.02, -.02, 0) has its centroid
    # a third of the way from the vertical edge: -0.02 + 0.02 / 3.
    centroid = {"NA": -0.04 / 3, "MA": 0.0, "PA": 0.04 / 3}
    paper = {  # Table I, rows SL ML BL, columns SD MD BD
        "conservative": "NA NA NA / NA NA MA / NA NA PA",
        "moderate": "NA MA MA / MA MA MA / MA MA PA",
        "aggressive": "NA MA PA / MA MA PA / PA PA PA",
    }
    for rules, text in paper.items():
        rows = [row.split() for row in text.split("/")]
        for i, l in enumerate((0.0, 2.5, 5.0)):
            for j, e in enumerate((0.0, 90.0, 180.0)):
                vec, _ = _both(e, l, rules)
                assert vec == pytest.approx(centroid[rows[i][j]], abs=1e-15), (rules, e, l)


def test_two_equal_clips_by_hand() -> None:
    # conservative, e = 180 (BD = 1), l = 3.75 (ML = BL = 0.5): MA and PA clipped at
    # 0.5. The aggregate rises from -0.02 to 0.5 at -0.01, then stays at 0.5 to 0.02.
    expected = _centroid([(-0.02, -0.01, 0.0, 0.5), (-0.01, 0.02, 0.5, 0.5)])
    assert expected == pytest.approx(1 / 420, rel=1e-12)
    assert _both(180.0, 3.75, "conservative")[0] == pytest.approx(1 / 420, abs=1e-15)
    # moderate, e = 45 (SD = MD = 0.5), l = 0: the mirror image.
    assert _both(45.0, 0.0, "moderate")[0] == pytest.approx(-1 / 420, abs=1e-15)


def test_unequal_clips_with_a_crossing_by_hand() -> None:
    # aggressive, e = 0 (SD = 1), l = 0.625 (SL = 0.75, ML = 0.25): NA clipped at 0.75,
    # MA at 0.25. NA's falling edge -y/0.02 meets MA's plateau 0.25 at y = -0.005.
    pieces = [
        (-0.02, -0.015, 0.75, 0.75),
        (-0.015, -0.005, 0.75, 0.25),
        (-0.005, 0.015, 0.25, 0.25),
        (0.015, 0.02, 0.25, 0.0),
    ]
    expected = _centroid(pieces)
    assert expected == pytest.approx(-8.4375e-5 / 0.014375, rel=1e-12)
    assert _both(0.0, 0.625, "aggressive")[0] == pytest.approx(expected, abs=1e-15)


def _quad_reference(e: float, l: float, rules: str) -> float:
    """Independent reference: the aggregate integrated by adaptive quadrature."""
    from cosurg.control.fuzzy import OUTPUT_TERMS, TABLE_I

    def tri(x: float, a: float, b: float, c: float) -> float:
        left = 1.0 if b == a else (x - a) / (b - a)
        right = 1.0 if c == b else (c - x) / (c - b)
        return max(0.0, min(left, right, 1.0)) if a <= x <= c else 0.0

    cfg = FuzzyConfig()
    me = [tri(e, *t) for t in cfg.direction_deg]
    ml = [tri(l, *t) for t in cfg.step_mm]
    clip = dict.fromkeys(OUTPUT_TERMS, 0.0)
    for i, row in enumerate(TABLE_I[rules]):
        for j, term in enumerate(row):
            clip[term] = max(clip[term], min(ml[i], me[j]))

    def agg(y: float) -> float:
        return max(
            min(clip[t], tri(y, *m)) for t, m in zip(OUTPUT_TERMS, cfg.delta_alpha, strict=True)
        )

    # Break at the vertices and where each term meets its clip level; quad finds the
    # crossings between terms by itself.
    points = {-0.01, 0.0, 0.01}
    for t, (a, b, c) in zip(OUTPUT_TERMS, cfg.delta_alpha, strict=True):
        points |= {a + clip[t] * (b - a), c - clip[t] * (c - b)}
    points -= {-0.02, 0.02}
    opts = {"points": sorted(points), "epsabs": 1e-17, "epsrel": 1e-12, "limit": 200}
    area = quad(agg, -0.02, 0.02, **opts)[0]  # type: ignore[arg-type]
    moment = quad(lambda y: y * agg(y), -0.02, 0.02, **opts)[0]  # type: ignore[arg-type]
    return moment / area


def test_matches_adaptive_quadrature() -> None:
    rng = np.random.default_rng(3)
    e, l = rng.uniform(0, 180, 20), rng.uniform(0, 5, 20)
    for rules in RULE_SETS:
        got = delta_alpha(e, l, rules)  # type: ignore[arg-type]
        ref = [_quad_reference(a, b, rules) for a, b in zip(e, l, strict=True)]
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)


SKFUZZY_WARNINGS = pytest.mark.filterwarnings("ignore::DeprecationWarning:skfuzzy.*")


@pytest.mark.slow
@SKFUZZY_WARNINGS
def test_matches_scikit_fuzzy_on_a_dense_grid() -> None:
    # 1001-point universes; scikit-fuzzy's own discretisation error there is ~1e-8.
    pytest.importorskip("skfuzzy")
    rng = np.random.default_rng(0)
    e = np.concatenate([np.linspace(0, 180, 13), rng.uniform(0, 180, 3)])
    l = np.concatenate([np.linspace(0, 5, 6), rng.uniform(0, 5, 3)])
    ee, ll = (g.ravel() for g in np.meshgrid(e, l))
    for rules in RULE_SETS:
        ref = skfuzzy_reference(rules, resolution=1001)  # one system per simulation
        expected = [ref(a, b) for a, b in zip(ee, ll, strict=True)]
        np.testing.assert_allclose(delta_alpha(ee, ll, rules), expected, rtol=0, atol=1e-6)  # type: ignore[arg-type]


@SKFUZZY_WARNINGS
def test_skfuzzy_references_do_not_share_inputs() -> None:
    pytest.importorskip("skfuzzy")
    agg = skfuzzy_reference("aggressive", resolution=201)
    con = skfuzzy_reference("conservative", resolution=201)
    first = agg(150.0, 4.0)
    con(10.0, 0.5)
    assert agg(150.0, 4.0) == first


def test_out_of_universe_and_nan_inputs() -> None:
    for rules in RULE_SETS:
        assert _both(-50.0, -1.0, rules)[0] == _both(0.0, 0.0, rules)[0]
        assert _both(1e9, math.inf, rules)[0] == _both(180.0, 5.0, rules)[0]
        # NaN is the worst case: the upper end of its universe.
        assert _both(math.nan, 1.0, rules)[0] == _both(180.0, 1.0, rules)[0]
        assert _both(30.0, math.nan, rules)[0] == _both(30.0, 5.0, rules)[0]
        assert _both(math.nan, math.nan, rules)[0] == pytest.approx(0.04 / 3, abs=1e-15)


def test_vectorised_shapes_and_broadcasting() -> None:
    out = delta_alpha(np.zeros((2, 1)), np.linspace(0, 5, 4), "moderate")
    assert out.shape == (2, 4)
    assert delta_alpha(10.0, 1.0, "moderate").shape == ()


finite_or_not = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=300, deadline=None)
@given(finite_or_not, finite_or_not, st.sampled_from(RULE_SETS))
def test_delta_alpha_in_range(e: float, l: float, rules: str) -> None:
    vec, sca = _both(e, l, rules)
    assert -0.02 <= vec <= 0.02 and -0.02 <= sca <= 0.02


@settings(max_examples=300, deadline=None)
@given(
    st.floats(0, 180),
    st.floats(0, 5),
    st.floats(-1e-4, 1e-4),
    st.floats(-1e-4, 1e-4),
    st.sampled_from(RULE_SETS),
)
def test_delta_alpha_continuous(e: float, l: float, de: float, dl: float, rules: str) -> None:
    # Lipschitz bound. min and max are 1-Lipschitz, so every clip level moves by at
    # most d = |de|/90 + |dl|/2.5. The area A moves by at most 3 * 0.04 * d (each
    # term's support is <= 0.04 wide) and the centroid by at most 0.04 * that / A,
    # with A >= 0.0075 (some rule fires at >= 0.5; NA clipped at 0.5 has that area).
    d = abs(de) / 90 + abs(dl) / 2.5
    bound = 0.04 * (3 * 0.04 * d) / 0.0075
    a = ENGINE.delta_alpha_scalar(e, l, RULE_SETS.index(rules))
    b = ENGINE.delta_alpha_scalar(e + de, l + dl, RULE_SETS.index(rules))
    assert abs(a - b) <= bound + 1e-15


def test_rule_set_for_distance() -> None:
    assert rule_set_for_distance(0.0) == "conservative"
    assert rule_set_for_distance(0.2) == "conservative"
    assert rule_set_for_distance(0.2 + 1e-12) == "moderate"
    assert rule_set_for_distance(0.4) == "moderate"
    assert rule_set_for_distance(0.4 + 1e-12) == "aggressive"
    assert rule_set_for_distance(math.nan) == "aggressive"
    assert rule_set_for_distance(1.0, thresholds_mm=(1.0, 2.0)) == "conservative"
    assert rule_set_for_distance(1.5, thresholds_mm=(1.0, 2.0)) == "moderate"
    with pytest.raises(ConfigError, match="thresholds_mm"):
        rule_set_for_distance(0.1, thresholds_mm=(0.4, 0.2))


def test_bad_configuration_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="rules"):
        delta_alpha(1.0, 1.0, "reckless")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="triangle"):
        FuzzyConfig(direction_deg=((0, 0, 90), (0, 90, 200), (90, 180, 180)))
    with pytest.raises(ConfigError, match="triangle"):
        FuzzyConfig(step_mm=((0, 0, 2.5), (3, 2.5, 5), (2.5, 5, 5)))


def test_custom_triangles_by_hand() -> None:
    # Narrower output terms that leave gaps: the tables must still be exact.
    cfg = FuzzyConfig(
        delta_alpha=((-0.02, -0.015, -0.005), (-0.008, 0.0, 0.012), (0.004, 0.02, 0.02))
    )
    eng = engine(cfg)
    # aggressive, e = 180, l = 5: only PA fires, fully; centroid of tri(0.004, .02, .02).
    assert eng.delta_alpha_scalar(180.0, 5.0, 2) == pytest.approx((0.004 + 0.04) / 3, abs=1e-15)
    # conservative, e = 180, l = 3.75: MA and PA at 0.5, overlapping on [0.004, 0.012].
    # MA clipped: (-0.008, 0) -> (-0.004, .5) -> (0.006, .5) -> (0.012, 0); PA clipped:
    # (0.004, 0) -> (0.012, .5) -> (0.02, .5). They cross where MA's fall meets PA's
    # rise: .5 (0.012 - y)/0.006 = .5 (y - 0.004)/0.008 -> y = 0.0085714..., h = 0.2857...
    y = (0.012 / 0.006 + 0.004 / 0.008) / (1 / 0.006 + 1 / 0.008)
    h = 0.5 * (0.012 - y) / 0.006
    pieces = [
        (-0.008, -0.004, 0.0, 0.5),
        (-0.004, 0.006, 0.5, 0.5),
        (0.006, y, 0.5, h),
        (y, 0.012, h, 0.5),
        (0.012, 0.02, 0.5, 0.5),
    ]
    vec = float(eng.delta_alpha(180.0, 3.75, "conservative"))
    assert vec == pytest.approx(_centroid(pieces), abs=1e-15)
    assert eng.delta_alpha_scalar(180.0, 3.75, 0) == pytest.approx(vec, abs=1e-15)
