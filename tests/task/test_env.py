"""The Gymnasium environment: check_env, seeding, NaN actions, termination, reward."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from cosurg.planning import smooth_path
from cosurg.task.env import TrajectoryFollowEnv
from cosurg.task.registration import ENV_ID, register
from cosurg.task.trajectory_follow import TaskConfig, disturbance_vector, trial_seeds

U = np.linspace(0.0, 1.0, 81)
REFERENCE = np.stack([15.0 + 55.0 * U, 30.0 + 20.0 * np.sin(np.pi * U), 15.0 + 15.0 * U], axis=1)
PLANNED = smooth_path(REFERENCE)

# check_env recommends a normalised action space; ours is the workspace in mm, by design.
pytestmark = pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")


def _env(mode: str = "auto", disturbance: bool = True, **kw) -> TrajectoryFollowEnv:
    return TrajectoryFollowEnv(mode=mode, disturbance=disturbance, reference_mm=REFERENCE,
                               planned_mm=PLANNED, **kw)


def _distance_to_polyline(p: np.ndarray, pts: np.ndarray) -> float:
    a, d = pts[:-1], np.diff(pts, axis=0)
    t = np.clip(np.einsum("ij,ij->i", p - a, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * d - p, axis=1)))


def _tracking_actions(n: int, speed_mm_s: float = 15.0, period_s: float = 0.01) -> np.ndarray:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(REFERENCE, axis=0), axis=1))])
    q = np.minimum(speed_mm_s * period_s * np.arange(n), s[-1])
    return np.stack([np.interp(q, s, REFERENCE[:, i]) for i in range(3)], axis=1)


def test_check_env_passes():
    for mode in ("none", "simple", "auto"):
        env = _env(mode)
        check_env(env, skip_render_check=True)
        env.close()


def test_registered_make():
    register()
    register()  # idempotent
    assert ENV_ID in gymnasium.registry
    env = gymnasium.make(ENV_ID, path=1, disturbance=True, mode="auto", backend="kinematic",
                         reference_mm=REFERENCE, planned_mm=PLANNED)
    obs, info = env.reset(seed=0)
    assert set(obs) == {"tool_mm", "nearest_mm", "target_mm"}
    np.testing.assert_allclose(obs["tool_mm"], REFERENCE[0], atol=1e-9)
    np.testing.assert_allclose(obs["target_mm"], REFERENCE[-1])
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def _rollout(env: TrajectoryFollowEnv, seed: int, actions: np.ndarray) -> list:
    out: list = [env.reset(seed=seed)]
    for a in actions:
        out.append(env.step(a))
    return out


def _assert_same(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, tuple | list):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _assert_same(x, y)
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b)
    else:
        assert a == b


def test_reset_seed_is_deterministic():
    actions = _tracking_actions(400)
    env = _env()
    first = _rollout(env, 5, actions)
    second = _rollout(env, 5, actions)
    _assert_same(first, second)
    other = _env()
    _assert_same(first, _rollout(other, 5, actions))
    rec = env.record()
    rng, _ = trial_seeds(5)
    np.testing.assert_array_equal(rec.disturbance_vector_mm, disturbance_vector(rng, 10.0))
    _rollout(env, 6, actions[:1])
    assert not np.array_equal(env.record().disturbance_vector_mm, rec.disturbance_vector_mm)


def test_nan_action_keeps_the_hand():
    env = _env("none", disturbance=False)
    obs, _ = env.reset(seed=0)
    a = REFERENCE[0] + np.array([1.0, 0.0, 0.0])
    obs, *_ = env.step(a)
    np.testing.assert_allclose(obs["tool_mm"], a, atol=1e-9)
    y = a[1] - 0.5  # within the rate limit of 1 mm per tick
    obs, reward, term, trunc, info = env.step(np.array([np.nan, y, np.nan]))
    # x and z keep their previous values; only y moves.
    np.testing.assert_allclose(obs["tool_mm"], [a[0], y, a[2]], atol=1e-9)
    assert np.isfinite(reward) and not term and not trunc
    obs, *_ = env.step(np.full(3, np.nan))
    np.testing.assert_allclose(obs["tool_mm"], [a[0], y, a[2]], atol=1e-9)
    # Beyond the box: clipped into it.
    obs, *_ = env.step(np.array([1e6, -1e6, np.inf]))
    assert np.all(np.isfinite(obs["tool_mm"]))


def test_reward_is_minus_distance_to_reference():
    env = _env("none", disturbance=False)
    env.reset(seed=0)
    for a in (REFERENCE[10] + [0.0, 0.0, 3.0], REFERENCE[20] + [2.0, -1.0, 0.0]):
        obs, reward, _, _, info = env.step(a)
        expected = _distance_to_polyline(obs["tool_mm"], REFERENCE)
        assert reward == pytest.approx(-expected, abs=1e-9)
        assert info["distance_to_path_mm"] == pytest.approx(expected, abs=1e-9)
        assert _distance_to_polyline(obs["nearest_mm"], REFERENCE) == pytest.approx(0.0,
                                                                                   abs=1e-9)
        assert info["alpha"] == 0.0 and info["rule"] == -1 and info["rule_set"] is None


def test_terminates_on_success_and_truncates_at_time_limit():
    env = _env("auto", disturbance=True)
    obs, _ = env.reset(seed=0)
    term = trunc = False
    hand = REFERENCE[0].copy()
    for p in _tracking_actions(1000, speed_mm_s=10.0):
        hand = hand + (p - obs["tool_mm"])  # a closed-loop operator
        obs, _, term, trunc, info = env.step(hand)
        if term or trunc:
            break
    assert term and not trunc and info["success"]
    assert info["rule_set"] in ("conservative", "moderate", "aggressive")
    rec = env.record()
    assert rec.success and np.linalg.norm(rec.measured[-1] - REFERENCE[-1]) <= 1.0

    cfg = dataclasses.replace(TaskConfig(), time_limit_s=0.2)
    env = _env("none", disturbance=False, config=cfg)
    env.reset(seed=0)
    for k in range(20):
        *_, term, trunc, _ = env.step(REFERENCE[0])
        assert not term and trunc == (k == 19)


def test_import_is_light():
    code = ("import sys, cosurg.task; cosurg.task.register_envs(); "
            "print(sorted(m for m in ('mujoco', 'matplotlib', 'scipy', 'cosurg.task.env', "
            "'cosurg.task.trajectory_follow', 'cosurg.control') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.slow
def test_bundled_path_learns_its_path():
    env = gymnasium.make(ENV_ID, path=1, disturbance=True, mode="auto")
    obs, _ = env.reset(seed=1)
    task = env.unwrapped.task
    np.testing.assert_allclose(task.planned_mm[0], task.reference_mm[0], atol=1e-9)
    np.testing.assert_allclose(task.planned_mm[-1], task.reference_mm[-1], atol=1e-9)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_trial_keyword_is_deprecated_for_path():
    with pytest.warns(DeprecationWarning, match="path="):
        env = gymnasium.make(ENV_ID, trial=2, disturbance=False, mode="none").unwrapped
    try:
        np.testing.assert_array_equal(env.task.reference_mm, gymnasium.make(
            ENV_ID, path=2, disturbance=False, mode="none").unwrapped.task.reference_mm)
    finally:
        env.close()
