"""Simulated participants: tremor, delay, intermittency, dead zone, skill, determinism."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal, stats

from cosurg.errors import ConfigError, DataError
from cosurg.operators import (
    InputDevice,
    ParticipantParams,
    SimulatedParticipant,
    check_input_device,
    sample_participants,
)
from cosurg.operators.simulated import _quintic, perceived_path, tremor_ar2

DT = 0.01
PARTICIPANTS = sample_participants()


def _curve(kind: int = 0, n: int = 600) -> np.ndarray:
    """A smooth 3-D reference of about 100 mm inside the default workspace box [mm]."""
    u = np.linspace(0.0, 1.0, n)[:, None]
    if kind == 0:
        x, y, z = 15 + 75 * u, 50 + 20 * np.sin(np.pi * u), 20 + 15 * np.sin(2 * np.pi * u) ** 2
    elif kind == 1:
        x, y, z = 20 + 60 * u, 20 + 60 * u**2, 30 + 20 * np.sin(1.5 * np.pi * u)
    else:
        x, y, z = 50 + 30 * np.cos(np.pi * u), 50 + 30 * np.sin(np.pi * u), 15 + 35 * u
    return np.hstack([x, y, z])


def _distance_to_polyline(ref: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Exact point-to-polyline distance, vectorised (independent of the model's search)."""
    a, d = ref[:-1], np.diff(ref, axis=0)
    u = np.clip(np.einsum("psk,sk->ps", pts[:, None, :] - a[None], d) / np.sum(d * d, 1), 0, 1)
    q = a[None] + u[..., None] * d[None]
    return np.sqrt(np.min(np.sum((pts[:, None, :] - q) ** 2, axis=-1), axis=1))


def _run(params, ref, seed=0, t_max=20.0, offset=None, stop_radius=None, extra_s=0.0):
    """Direct teleoperation: the tool is the hand one period later (+ an optional offset(t)).

    Returns (hand (N, 3), tool (N, 3), t_done or None, participant).
    """
    sp = SimulatedParticipant(params)
    target = ref[-1]
    hand = sp.reset(ref, ref[0], target, DT, seed=seed)
    n = round(t_max / DT)
    H, P = np.empty((n, 3)), np.empty((n, 3))
    t_done, n_end = None, n
    for k in range(n):
        t = k * DT
        tool = hand + (offset(t) if offset is not None else 0.0)
        hand = sp.read(t, tool)
        H[k], P[k] = hand, tool
        if t_done is None and np.linalg.norm(tool - target) < 1.0:
            t_done = t
            if stop_radius is not None:
                n_end = min(n, k + 1 + round(extra_s / DT))
        if k + 1 >= n_end:
            break
    m = k + 1
    return H[:m], P[:m], t_done, sp


# --- tremor ---------------------------------------------------------------------


@pytest.mark.parametrize("f0,q,rms", [(8.0, 4.0, 0.02), (10.0, 4.0, 0.01), (12.0, 3.0, 0.03)])
def test_tremor_ar2_stationary_sd_matches_simulation(f0, q, rms):
    a1, a2, b = tremor_ar2(f0, q, rms, DT)
    e = np.random.default_rng(0).standard_normal(400_000)
    x = signal.lfilter([b], [1.0, -a1, -a2], e)[1000:]
    assert np.std(x) == pytest.approx(rms, rel=0.02)
    f, pxx = signal.welch(x, fs=1 / DT, nperseg=1024)
    assert f[np.argmax(pxx)] == pytest.approx(f0, abs=0.3)


@pytest.mark.parametrize("p", PARTICIPANTS, ids=lambda p: p.name)
def test_tremor_spectrum_and_rms_at_the_tool_on_a_hold(p):
    ref = _curve(0)
    H, _, t_done, sp = _run(p, ref, seed=4, t_max=60.0, stop_radius=1.0, extra_s=22.0)
    assert t_done is not None
    onsets = sp.onsets_s
    hold = H[round((t_done + 2.0) / DT) :]  # settled: nothing but tremor moves the hand
    assert len(hold) >= 1900
    assert not np.any(onsets > t_done + 2.0), "the participant kept correcting during the hold"
    x = signal.detrend(hold, axis=0, type="constant")
    rms_3d = np.sqrt(np.mean(np.sum(x**2, axis=1)))
    expected = p.tremor_rms_hand_mm * p.motion_scale
    assert rms_3d == pytest.approx(expected, rel=0.2)
    assert 0.005 <= rms_3d <= 0.1  # tens of um at the tool
    f, pxx = signal.welch(x, fs=1 / DT, nperseg=256, axis=0)
    f_peak = f[np.argmax(pxx.sum(axis=1))]
    assert 8.0 <= f_peak <= 12.0
    assert f_peak == pytest.approx(p.tremor_hz, abs=1.0)


# --- delay, intermittency, dead zone ---------------------------------------------


@pytest.mark.parametrize("p", PARTICIPANTS, ids=lambda p: p.name)
def test_reaction_to_a_step_of_the_tool_starts_after_the_delay(p):
    ref = _curve(1)
    H0, P0, _, sp0 = _run(p, ref, seed=7, t_max=5.0)
    # a 10 mm step of the tool at t = 3 s, perpendicular to the path there
    k3 = round(3.0 / DT)
    i = np.argmin(np.linalg.norm(ref - P0[k3], axis=1))
    tangent = ref[min(i + 1, len(ref) - 1)] - ref[max(i - 1, 0)]
    normal = np.cross(tangent, [0.0, 0.0, 1.0])
    step = 10.0 * normal / np.linalg.norm(normal)
    H1, P1, _, sp1 = _run(p, ref, seed=7, t_max=5.0, offset=lambda t: step if t >= 3.0 else 0.0)
    differs = np.flatnonzero(np.any(H0 != H1, axis=1))
    assert len(differs) > 0, "the participant never reacted to the step"
    t_react = differs[0] * DT
    assert t_react >= 3.0 + p.delay_s - DT / 2  # no reaction before it can see the step
    assert t_react <= 3.0 + p.delay_s + p.refractory_s + 2 * DT  # but it does react
    # the first onset that the step changed comes after the delay too
    o0, o1 = sp0.onsets_s, sp1.onsets_s
    m = min(len(o0), len(o1))
    changed = np.flatnonzero(o0[:m] != o1[:m])
    first = o1[changed[0]] if len(changed) else o1[m]
    assert 3.0 + p.delay_s - DT / 2 <= first <= t_react
    # and it corrects: the tool's distance to the path shrinks after the reaction
    d = _distance_to_polyline(ref, P1)
    k_r = round(t_react / DT)
    assert d[k_r] > 8.0
    assert d[k_r + round(1.2 / DT)] < 0.3 * d[k_r]


@pytest.mark.parametrize("p", PARTICIPANTS, ids=lambda p: p.name)
def test_onsets_are_intermittent(p):
    long_gaps = 0
    for kind in (0, 1, 2):
        _, _, t_done, sp = _run(p, _curve(kind), seed=2)
        assert t_done is not None
        gaps = np.diff(sp.onsets_s[sp.onsets_s <= t_done])
        assert len(gaps) >= 5
        assert np.all(gaps >= p.refractory_s - 1e-9)
        long_gaps += int(np.sum(gaps > p.refractory_s + 1.5 * DT))
    # the dead zone skips chances to correct (with no dead zone every gap would be
    # the refractory time rounded up to the next tick)
    assert long_gaps >= 3


@pytest.mark.parametrize("p", PARTICIPANTS, ids=lambda p: p.name)
def test_errors_below_the_dead_zone_are_not_corrected(p):
    ref = _curve(2)
    target = ref[-1]
    H, P, t_done, sp = _run(p, ref, seed=3, t_max=40.0, stop_radius=1.0, extra_s=3.0)
    assert t_done is not None
    hold = H[-100:].mean(axis=0)  # settled hand (= tool, tremor averaged out)
    e0 = hold - target
    direction = np.array([1.0, -2.0, 2.0]) / 3.0
    n0 = len(H)
    for scale, expect_onset in ((0.4, False), (2.0, True)):
        # a step of the tool that puts it at scale * dead zone from the target
        step = -e0 + scale * p.dead_zone_mm * direction
        sp2 = SimulatedParticipant(p)
        hand = sp2.reset(ref, ref[0], target, DT, seed=3)
        for k in range(n0 + 200):
            t = k * DT
            tool = hand + (step if k >= n0 else 0.0)
            hand = sp2.read(t, tool)
        late = sp2.onsets_s[sp2.onsets_s >= n0 * DT]
        assert (len(late) > 0) == expect_onset, (scale, late)
        if expect_onset:
            assert late[0] <= n0 * DT + p.delay_s + p.refractory_s + 2 * DT


# --- task performance ------------------------------------------------------------


@pytest.mark.parametrize("kind", [0, 1, 2])
@pytest.mark.parametrize("p", PARTICIPANTS, ids=lambda p: p.name)
def test_direct_teleoperation_reaches_the_target_and_follows_the_path(p, kind):
    ref = _curve(kind)
    _, P, t_done, _ = _run(p, ref, seed=kind)
    assert t_done is not None and t_done < 20.0
    assert t_done > 2.0  # a ~100 mm path at 12-22 mm/s: not instantaneous
    d = _distance_to_polyline(ref, P[: round(t_done / DT)])
    # order of 0.5-3 mm; the lower bound rules out tracking better than a person could
    assert 0.15 <= d.mean() <= 3.0
    assert d.max() < 8.0


def _mean_errors(participants, seeds=(0, 1, 2, 3)) -> np.ndarray:
    out = []
    for p in participants:
        errs = []
        for kind in (0, 1, 2):
            for seed in seeds:
                ref = _curve(kind)
                _, P, t_done, _ = _run(p, ref, seed=seed)
                assert t_done is not None
                errs.append(_distance_to_polyline(ref, P[: round(t_done / DT)]).mean())
        out.append(np.mean(errs))
    return np.array(out)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_skill_orders_the_path_error_at_equal_speed(seed):
    # Skill sets the precision parameters; speed and look-ahead are personal and
    # drawn independently, so compare at a common speed (the speed-accuracy trade-off).
    ps = [
        dataclasses.replace(p, speed_mm_s=16.0, lookahead_s=0.45, submovement_s=0.3)
        for p in sample_participants(5, seed=seed)
    ]
    err = _mean_errors(ps)
    rho = stats.spearmanr(np.arange(5), err).statistic
    assert rho >= 0.8, err
    assert err[0] < err[-1]


def test_default_set_p1_more_precise_than_p5():
    err = _mean_errors([PARTICIPANTS[0], PARTICIPANTS[-1]], seeds=(0, 1))
    assert err[0] < err[1]


# --- sampling, determinism, robustness --------------------------------------------


def test_sample_participants_is_seeded_and_ordered_by_skill():
    a, b = sample_participants(5, seed=11), sample_participants(5, seed=11)
    c = sample_participants(5)
    assert a == b and a != c
    assert [p.name for p in a] == ["P1", "P2", "P3", "P4", "P5"]
    assert [p.skill for p in a] == sorted(p.skill for p in a)
    for ps in (a, c):
        for field in ("delay_s", "refractory_s", "dead_zone_mm", "sdn_coef", "tremor_rms_hand_mm"):
            v = [getattr(p, field) for p in ps]
            assert stats.spearmanr(np.arange(5), v).statistic > 0.5, (field, v)
    for p in a + c:
        assert 0.15 <= p.delay_s <= 0.25 and 0.17 <= p.refractory_s <= 0.25
        assert 8.0 <= p.tremor_hz <= 12.0 and 0.05 <= p.tremor_rms_hand_mm <= 0.2
        assert 12.0 <= p.speed_mm_s <= 22.0


def test_seeded_determinism():
    p, ref = PARTICIPANTS[2], _curve(1)
    h1, _, _, _ = _run(p, ref, seed=5, t_max=4.0)
    h2, _, _, _ = _run(p, ref, seed=5, t_max=4.0)
    h3, _, _, _ = _run(p, ref, seed=6, t_max=4.0)
    np.testing.assert_array_equal(h1, h2)
    assert not np.array_equal(h1, h3)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_tool_readings_keep_the_output_finite(bad):
    p, ref = PARTICIPANTS[4], _curve(0)
    sp = SimulatedParticipant(p)
    hand = sp.reset(ref, ref[0], ref[-1], DT, seed=1)
    out = []
    for k in range(1500):
        tool = hand.copy()
        if 100 <= k < 160 or k % 37 == 0:
            tool[k % 3] = bad
        hand = sp.read(k * DT, tool)
        out.append(hand)
    out = np.array(out)
    assert np.all(np.isfinite(out))
    assert np.linalg.norm(out[-1] - ref[-1]) < 1.0  # dropped samples do not stop the trial
    sp.reset(ref, ref[0], ref[-1], DT, seed=1)
    assert np.all(np.isfinite(sp.read(0.0, np.full(3, np.nan))))  # nothing valid seen yet


def test_conforms_to_input_device():
    sp = SimulatedParticipant(PARTICIPANTS[0])
    assert isinstance(sp, InputDevice)
    check_input_device(sp)


def test_check_input_device_rejects_a_broken_device():
    class Aliasing:
        def __init__(self):
            self.h = np.zeros(3)

        def reset(self, reference_mm, start_mm, target_mm, period_s, seed=None):
            self.h = np.array(start_mm, dtype=float)
            return self.h.copy()

        def read(self, t_s, tool_mm):
            return self.h  # the same object every call

        def close(self):
            pass

    class NaNDevice(Aliasing):
        def read(self, t_s, tool_mm):
            return np.asarray(tool_mm, dtype=float) * 1.0

    with pytest.raises(ConfigError, match="same array"):
        check_input_device(Aliasing())
    with pytest.raises(ConfigError, match="NaN"):
        check_input_device(NaNDevice())
    with pytest.raises(ConfigError, match="missing method"):
        check_input_device(object())


def test_invalid_inputs_raise_config_errors():
    with pytest.raises(ConfigError, match="delay_s"):
        ParticipantParams(delay_s=-0.1)
    with pytest.raises(ConfigError, match="sdn_coef"):
        ParticipantParams(sdn_coef=float("nan"))
    with pytest.raises(ConfigError, match="n must be"):
        sample_participants(0)
    sp = SimulatedParticipant(ParticipantParams())
    with pytest.raises(ConfigError, match="before reset"):
        sp.read(0.0, np.zeros(3))
    with pytest.raises(DataError, match="reference_mm"):
        sp.reset(np.zeros((5, 2)), np.zeros(3), np.ones(3), DT)
    with pytest.raises(DataError, match="start_mm"):
        sp.reset(_curve(0), np.full(3, np.nan), np.ones(3), DT)
    with pytest.raises(ConfigError, match="2 points"):
        sp.reset(np.zeros((5, 3)), np.zeros(3), np.zeros(3), DT)
    with pytest.raises(ConfigError, match="period_s"):
        sp.reset(_curve(0), np.zeros(3), np.ones(3), 0.0)
    sp.reset(_curve(0), _curve(0)[0], _curve(0)[-1], DT)
    with pytest.raises(ConfigError, match="shape"):
        sp.read(0.0, np.zeros(4))


def test_perceived_path_drops_jitter_and_keeps_the_ends():
    rng = np.random.default_rng(0)
    clean = _curve(0, n=2000)
    noisy = clean + rng.normal(0, 0.1, clean.shape)
    noisy = np.vstack([np.repeat(noisy[:1], 50, axis=0), noisy])  # a dwell at the start
    out = perceived_path(noisy)
    np.testing.assert_array_equal(out[0], noisy[0])
    np.testing.assert_array_equal(out[-1], noisy[-1])
    seg = np.linalg.norm(np.diff(out, axis=0), axis=1)
    assert np.all(seg > 0.2)
    arc_clean = np.linalg.norm(np.diff(clean, axis=0), axis=1).sum()
    assert seg.sum() == pytest.approx(arc_clean, rel=0.05)  # jitter does not inflate it
    assert _distance_to_polyline(clean, out).max() < 0.5


@settings(max_examples=200, deadline=None)
@given(
    st.floats(-50, 50), st.floats(-50, 50), st.floats(-500, 500), st.floats(-50, 50),
    st.floats(0.05, 2.0),
)  # fmt: skip
def test_quintic_meets_its_boundary_conditions(d, v0, a0, v1, T):
    c = np.array(_quintic(d, v0, a0, v1, T))
    i = np.arange(1, 6)
    x1 = c.sum()
    xd = lambda s: np.sum(i * c * s ** (i - 1)) / T  # noqa: E731
    xdd = lambda s: np.sum(i * (i - 1) * c * s ** np.maximum(i - 2, 0)) / T**2  # noqa: E731
    scale = 1.0 + abs(d) + abs(v0) * T + abs(a0) * T * T + abs(v1) * T
    assert x1 == pytest.approx(d, abs=1e-9 * scale)
    assert xd(0.0) == pytest.approx(v0, abs=1e-9 * scale / T)
    assert xdd(0.0) == pytest.approx(a0, abs=1e-9 * scale / T**2)
    assert xd(1.0) == pytest.approx(v1, abs=1e-9 * scale / T)
    assert xdd(1.0) == pytest.approx(0.0, abs=1e-9 * scale / T**2)
