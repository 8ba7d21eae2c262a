"""The shared-control tick: eq. (9), Algorithm 2, safety limits, robustness, allocation."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cosurg.control.arbitration import ArbitrationConfig
from cosurg.control.fuzzy import delta_alpha, rule_set_for_distance
from cosurg.control.prediction import ConstantVelocityPredictor, LMSConfig, LMSPredictor
from cosurg.control.shared import SharedControlConfig, SharedController, blend
from cosurg.errors import ConfigError, DataError
from cosurg.planning.potential_field import PotentialField
from cosurg.workspace import Workspace


@pytest.fixture(scope="module")
def field(helix) -> PotentialField:
    return PotentialField(helix(407))  # ~0.25 mm spacing


def hand_trace(path: np.ndarray, n: int, seed: int) -> np.ndarray:
    """A hand moving along the path at ~0.2 mm per period, with drift and tremor."""
    rng = np.random.default_rng(seed)
    s = np.minimum(np.arange(n) * 0.8, len(path) - 1)
    base = path[s.astype(int)]
    wobble = np.c_[np.sin(np.arange(n) / 15.0), np.cos(np.arange(n) / 23.0), np.zeros(n)]
    return base + 0.8 * wobble + rng.normal(scale=0.03, size=(n, 3))


def controller(field: PotentialField, mode: str = "auto", **kw) -> SharedController:
    cfg = SharedControlConfig(arbitration=ArbitrationConfig(mode=mode, **kw))
    return SharedController(field, cfg)


# -- eq. (9) -------------------------------------------------------------------

vec = st.tuples(*[st.floats(-1e3, 1e3)] * 3)


@settings(max_examples=100, deadline=None)
@given(st.floats(0.0, 1.0), vec, vec)
def test_blend_endpoints_and_convexity(alpha: float, ua: tuple, uh: tuple) -> None:
    np.testing.assert_array_equal(blend(0.0, ua, uh), uh)
    np.testing.assert_array_equal(blend(1.0, ua, uh), ua)
    np.testing.assert_allclose(
        blend(alpha, ua, uh), alpha * np.array(ua) + (1 - alpha) * np.array(uh), atol=1e-9
    )


def test_none_mode_follows_the_hand_exactly(field: PotentialField) -> None:
    sc = controller(field, "none")
    hands = hand_trace(field.path.points, 200, seed=1)
    sc.reset(hands[0], hands[0])
    for h in hands[1:]:
        np.testing.assert_allclose(sc.step(h), h, atol=1e-9)
        assert sc.alpha == 0.0


def test_alpha_one_follows_the_field(field: PotentialField) -> None:
    sc = controller(field, "simple", alpha=1.0)
    hands = hand_trace(field.path.points, 100, seed=2)
    x = field.path.points[3] + [1.0, -2.0, 0.5]
    sc.reset(x, hands[0])
    for h in hands[1:]:
        expected = field.step(x)
        x = sc.step(h).copy()
        np.testing.assert_allclose(x, expected, atol=1e-9)
        np.testing.assert_allclose(sc.u, sc.u_a, atol=1e-12)


# -- safety limits ---------------------------------------------------------------


def straight_field() -> PotentialField:
    return PotentialField(np.linspace([10.0, 50.0, 30.0], [90.0, 50.0, 30.0], 321))


@pytest.mark.parametrize("alpha", [0.0, 0.5, 0.8])
def test_hand_jump_is_rate_limited_and_carried_over(alpha: float) -> None:
    pf = straight_field()
    mode = "none" if alpha == 0.0 else "simple"
    arb = ArbitrationConfig(mode=mode, alpha=alpha)
    cfg = SharedControlConfig(arbitration=arb, max_speed_mm_s=100.0)  # 1 mm per 10 ms
    sc = SharedController(pf, cfg)
    start = pf.path.points[0]
    sc.reset(start, start)
    hand = start.copy()
    for _ in range(5):
        sc.step(hand)
    x_before = sc.tool_position.copy()
    hand = hand + [0.0, 0.0, 10.0]  # the paper's 10 mm step disturbance
    moved = np.zeros(3)
    autonomy = np.zeros(3)
    limited = 0
    for _ in range(25):
        sc.step(hand)
        assert np.linalg.norm(sc.u) <= 1.0 + 1e-12
        limited += np.linalg.norm(sc.u) > 1.0 - 1e-9
        moved += sc.u
        autonomy += sc.alpha * sc.u_a
    np.testing.assert_allclose(moved, sc.tool_position - x_before, atol=1e-9)
    # No motion is lost: what the hand contributed is exactly (1 - alpha) * 10 mm.
    np.testing.assert_allclose(moved - autonomy, [0.0, 0.0, 10.0 * (1.0 - alpha)], atol=1e-9)
    assert limited >= math.floor(10.0 * (1.0 - alpha)) - 1  # spread over several periods
    if alpha == 0.0:
        np.testing.assert_allclose(sc.tool_position, x_before + [0.0, 0.0, 10.0], atol=1e-9)


def test_tool_stays_in_the_workspace(field: PotentialField) -> None:
    ws = Workspace(lo=(20.0, 20.0, 0.0), hi=(80.0, 80.0, 70.0))
    sc = SharedController(
        field, SharedControlConfig(arbitration=ArbitrationConfig(mode="none")), workspace=ws
    )
    p = field.path.points[0]
    sc.reset(p, p)
    for k in range(1, 60):
        x = sc.step(p + [-1.0 * k, 0.0, 0.0])
        assert np.all(x >= ws.lo_mm) and np.all(x <= ws.hi_mm)
    assert sc.tool_position[0] == 20.0


def test_motion_into_a_wall_is_dropped_whether_fast_or_slow(field: PotentialField) -> None:
    # At the wall x = 100, hand motion beyond the wall is lost (the box clips it). A
    # 10 mm jump out is rate limited to 1 mm and clipped; its 9 mm remainder pushes
    # into the wall and must be dropped too, or it would cancel the way back. So a jump
    # out and a slow excursion out end in the same place once the hand is back.
    p = np.array([100.0, 50.0, 35.0])
    back = [p + [10.0 - 0.5 * k, 0.0, 0.0] for k in range(1, 41)]  # 10 mm out -> 10 mm in
    slow = [p + [0.5 * k, 0.0, 0.0] for k in range(1, 21)]
    ends = []
    for out in ([p + [10.0, 0.0, 0.0]], slow):
        sc = controller(field, "none")
        sc.reset(p, p)
        for h in out + back:
            sc.step(h)
        ends.append(sc.tool_position.copy())
    np.testing.assert_allclose(ends[0], ends[1], atol=1e-9)
    np.testing.assert_allclose(ends[1], p - [20.0, 0.0, 0.0], atol=1e-9)


# -- Algorithm 2 and the fuzzy inputs, against an independent reference ---------------


@pytest.mark.parametrize(
    ("mode", "predictor"),
    [("auto", LMSPredictor), ("simple", LMSPredictor), ("auto", ConstantVelocityPredictor)],
)
def test_tick_matches_step_by_step_reference(
    field: PotentialField, mode: str, predictor: type
) -> None:
    # LMSPredictor runs inside the tick kernel; other predictors are called from Python.
    m = 10
    cfg = SharedControlConfig(arbitration=ArbitrationConfig(mode=mode), max_speed_mm_s=500.0)
    sc = SharedController(field, cfg, predictor())  # a rate limit that never acts here
    ws = sc.workspace
    hands = hand_trace(field.path.points, 120, seed=3)
    hands[60:] += [0.0, 2.0, 0.0]  # a deviation, so that all rule sets appear
    sc.reset(field.path.points[0] + [0.0, 0.3, 0.0], hands[0])
    ref_pred = predictor()
    ref_pred.update(hands[0])
    rules_seen = set()
    for k in range(1, len(hands)):
        x_k, alpha = sc.tool_position.copy(), sc.alpha
        ref_pred.update(hands[k])
        h_pred = ref_pred.predict(m)
        u_h_pred = np.diff(np.vstack([hands[k], h_pred]), axis=0)
        xs, x = [], x_k
        for i in range(m):  # Algorithm 2, one step at a time
            u = alpha * (field.step(x) - x) + (1 - alpha) * u_h_pred[i]
            x = ws.clip(x + u)
            xs.append(x)
        c = field.path.closest(x_k)
        w = field.path.point_at(c.s_mm + m * field.step_length_mm) - x_k
        v = xs[-1] - x_k
        e = math.degrees(math.acos(np.clip(v @ w / np.linalg.norm(v) / np.linalg.norm(w), -1, 1)))
        rules = rule_set_for_distance(float(c.distance_mm))
        if mode == "auto":
            alpha_new = float(np.clip(alpha + delta_alpha(e, np.linalg.norm(v), rules), 0, 1))
        else:
            alpha_new = 0.5
        u_a = field.step(x_k) - x_k
        expected = ws.clip(x_k + alpha_new * u_a + (1 - alpha_new) * (hands[k] - hands[k - 1]))

        out = sc.step(hands[k], t=0.01 * k)
        np.testing.assert_allclose(sc.predicted_hand, h_pred, atol=1e-9)
        np.testing.assert_allclose(sc.predicted_positions, np.array(xs), atol=1e-9)
        assert sc.d_mm == pytest.approx(float(c.distance_mm), abs=1e-9)
        assert sc.l_mm == pytest.approx(float(np.linalg.norm(v)), abs=1e-9)
        assert sc.e_deg == pytest.approx(e, abs=1e-5)
        assert sc.alpha == pytest.approx(alpha_new, abs=1e-9)
        np.testing.assert_allclose(sc.u_a, u_a, atol=1e-9)
        np.testing.assert_allclose(out, expected, atol=1e-9)
        assert sc.t == 0.01 * k
        if mode == "auto":
            assert sc.rule_set == rules
            rules_seen.add(rules)
        else:
            assert sc.rule_set is None
    if mode == "auto":
        assert rules_seen == {"conservative", "moderate", "aggressive"}


# -- robustness ---------------------------------------------------------------------


def run(sc: SharedController, hands: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    sc.reset(hands[0] if np.all(np.isfinite(hands[0])) else sc.path.points[0], sc.path.points[0])
    xs, alphas = [], []
    for h in hands:
        xs.append(sc.step(h).copy())
        alphas.append(sc.alpha)
    return np.array(xs), np.array(alphas)


def noisy_hands(field: PotentialField, seed: int) -> np.ndarray:
    hands = hand_trace(field.path.points, 300, seed=seed)
    hands[50:] += [10.0, 0.0, 0.0]  # jump
    hands[120, 1] = np.nan
    hands[121] = np.inf
    hands[200:205] = 1e12
    return hands


def test_determinism(field: PotentialField) -> None:
    hands = noisy_hands(field, seed=4)
    x1, a1 = run(controller(field), hands)
    x2, a2 = run(controller(field), hands)
    np.testing.assert_array_equal(x1, x2)
    np.testing.assert_array_equal(a1, a2)
    sc = controller(field)
    x3, a3 = run(sc, hands)  # reset really resets
    x4, a4 = run(sc, hands)
    np.testing.assert_array_equal(x3, x4)
    np.testing.assert_array_equal(a3, a4)


def check_outputs(sc: SharedController) -> None:
    ws = sc.workspace
    assert 0.0 <= sc.alpha <= 1.0
    assert np.all(np.isfinite(sc.tool_position))
    assert np.all(ws.contains(sc.tool_position)) and np.all(ws.contains(sc.predicted_positions))
    for a in (sc.u_a, sc.u_h, sc.u, sc.predicted_positions, sc.planned_vector):
        assert np.all(np.isfinite(a))
    assert 0.0 <= sc.e_deg <= 180.0
    assert math.isfinite(sc.l_mm) and math.isfinite(sc.d_mm)


def test_nan_inf_and_jumps_keep_outputs_finite(field: PotentialField) -> None:
    for mode in ("none", "simple", "auto"):
        sc = controller(field, mode)
        sc.reset(field.path.points[0], field.path.points[0])
        for h in noisy_hands(field, seed=5):
            sc.step(h)
            check_outputs(sc)


special = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-200.0, 200.0),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 0.0]),
)


@settings(max_examples=60, deadline=None)
@given(
    st.sampled_from(["none", "simple", "auto"]),
    st.sampled_from(["lms", "plain", "cv"]),
    st.lists(st.tuples(special, special, special), min_size=1, max_size=12),
)
def test_outputs_finite_for_any_input(field: PotentialField, mode, predictor, hands) -> None:
    pred = {
        "lms": LMSPredictor(),
        "plain": LMSPredictor(LMSConfig(variant="plain")),
        "cv": ConstantVelocityPredictor(),
    }[predictor]
    cfg = SharedControlConfig(arbitration=ArbitrationConfig(mode=mode))
    sc = SharedController(field, cfg, predictor=pred)
    p = field.path.points[50]
    for h in [p + [10.0, 0.0, 0.0], *hands, p]:  # includes a 10 mm jump
        sc.step(h)
        check_outputs(sc)


# -- allocation -------------------------------------------------------------------------


def test_tick_allocates_nothing(helix) -> None:
    pf = PotentialField(helix(1000))
    sc = SharedController(pf)
    hands = [list(h) for h in hand_trace(pf.path.points, 1200, seed=6)]
    sc.reset(pf.path.points[0], hands[0])
    for h in hands[:200]:
        sc.step(h)
    tracemalloc.start()
    try:  # indexing, not slicing: a slice of the input list would itself allocate
        for k in range(200, 300):
            sc.step(hands[k])
        before, _ = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        for k in range(300, 1200):
            sc.step(hands[k])
        after, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert after - before <= 256, f"memory grew by {after - before} B over 900 ticks"
    # One temporary array of the 1000-point path would be 8000 B.
    assert peak - before < 2000, f"a tick allocated {peak - before} B at its peak"


# -- configuration ----------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs",
    [{"horizon": 0}, {"horizon": 2.5}, {"max_speed_mm_s": 0.0}, {"max_speed_mm_s": math.inf}],
)
def test_bad_configuration_raises(kwargs: dict) -> None:
    with pytest.raises(ConfigError):
        SharedControlConfig(**kwargs)


def test_bad_reset_raises(field: PotentialField) -> None:
    sc = controller(field)
    with pytest.raises(DataError, match="tool_position"):
        sc.reset([np.nan, 0.0, 0.0], [0.0, 0.0, 0.0])
    with pytest.raises(DataError, match="hand_position"):
        sc.reset([0.0, 0.0, 0.0], [0.0, 0.0])


def test_recorded_arrays_are_read_only(field: PotentialField) -> None:
    sc = controller(field)
    out = sc.step(field.path.points[1])
    assert out is sc.tool_position
    for a in (sc.tool_position, sc.u_a, sc.predicted_positions):
        with pytest.raises(ValueError):
            a[0] = 1.0


@pytest.mark.parametrize("mode", ["none", "simple", "auto"])
def test_outcome_only_changes_no_command_and_drops_only_the_unread_parts(
    field: PotentialField, mode: str
) -> None:
    """outcome_only: the same commands, u_a, alpha and predicted hand, bit for bit; with
    none and simple, Algorithm 2's track and the fuzzy inputs are NaN (auto keeps them)."""
    cfg = SharedControlConfig(arbitration=ArbitrationConfig(mode=mode, alpha=0.3))
    full, lean = SharedController(field, cfg), SharedController(field, cfg)
    lean.outcome_only = True
    assert lean.outcome_only and not full.outcome_only
    hands = hand_trace(field.path.points, 150, seed=5)
    hands[70:] += [0.0, 1.5, 0.0]
    for sc in (full, lean):
        sc.reset(field.path.points[0] + [0.0, 0.3, 0.0], hands[0])
    for h in hands[1:]:
        a, b = full.step(h).copy(), lean.step(h).copy()
        assert np.array_equal(a, b)
        assert full.alpha == lean.alpha
        assert np.array_equal(full.u_a, lean.u_a) or (mode == "none" and np.isnan(lean.u_a).all())
        assert np.array_equal(full.predicted_hand, lean.predicted_hand)
        if mode == "auto":
            assert np.array_equal(full.predicted_positions, lean.predicted_positions)
            assert (full.e_deg, full.l_mm, full.d_mm) == (lean.e_deg, lean.l_mm, lean.d_mm)
        else:
            assert np.isnan(lean.predicted_positions).all() and math.isnan(lean.e_deg)
            assert np.isfinite(full.predicted_positions).all() and math.isfinite(full.e_deg)
    lean.arbitration = full.arbitration  # a policy set from outside reads e, l, d: off
    assert not lean.outcome_only
