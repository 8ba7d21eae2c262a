"""Arbitration-v0: check_env, vectorisation, determinism, reward, actions, the equivalence
of an episode with run_trial(mode="learned:FILE"), and a PPO smoke run."""

from __future__ import annotations

import dataclasses
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from cosurg.control.learned import MLP, load_policy, save_policy
from cosurg.errors import ConfigError
from cosurg.operators.simulated import SimulatedParticipant, sample_participants
from cosurg.planning import smooth_path
from cosurg.task.arbitration_env import W_AUTHORITY, W_ERROR, W_SMOOTH, W_TIME, ArbitrationEnv
from cosurg.task.config import TaskConfig
from cosurg.task.registration import ARBITRATION_ENV_ID, register
from cosurg.task.trajectory_follow import TrialSpec, run_trial

U = np.linspace(0.0, 1.0, 81)
REFERENCE = np.stack([15.0 + 55.0 * U, 30.0 + 20.0 * np.sin(np.pi * U), 15.0 + 15.0 * U], axis=1)
PLANNED = smooth_path(REFERENCE)
PATHS = {"reference_mm": REFERENCE, "planned_mm": PLANNED}


def _sb3():
    return pytest.importorskip(
        "stable_baselines3",
        reason="stable-baselines3 is not installed: pip install -e '.[rl]' (the cosurg[rl] extra)",
    )


def _distance(p: np.ndarray) -> float:
    a, d = REFERENCE[:-1], np.diff(REFERENCE, axis=0)
    t = np.clip(np.einsum("ij,ij->i", p - a, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * d - p, axis=1)))


def _no_warnings(fn, *args, **kw) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fn(*args, **kw)
    assert [str(w.message) for w in caught] == []


def _policy(tmp_path, action: str = "delta", seed: int = 0):
    rng = np.random.default_rng(seed)
    w = [rng.normal(size=(16, 8)) * 0.5, rng.normal(size=(1, 16)) * 0.5]
    b = [rng.normal(size=16) * 0.1, np.array([0.1])]
    return save_policy(tmp_path / f"policy_{action}.npz", w, b, action=action)


def test_check_env_gymnasium_and_sb3_with_no_warning():
    register()
    env = gymnasium.make(ARBITRATION_ENV_ID, **PATHS)
    _no_warnings(check_env, env.unwrapped)
    _sb3()
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    _no_warnings(sb3_check_env, env.unwrapped, warn=True)
    env.close()


@pytest.mark.slow
def test_make_vec_env_and_subproc_vec_env_agree():
    _sb3()
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    a = np.full((2, 1), 0.5, np.float32)
    runs = []
    for cls in (None, SubprocVecEnv):
        venv = make_vec_env(
            f"cosurg:{ARBITRATION_ENV_ID}", n_envs=2, seed=7, env_kwargs=PATHS, vec_env_cls=cls
        )
        obs = [venv.reset()] + [venv.step(a)[0] for _ in range(30)]
        venv.close()
        runs.append(np.array(obs))
    assert runs[0].shape == (31, 2, 8) and runs[0].dtype == np.float32
    np.testing.assert_array_equal(runs[0], runs[1])


def test_seeded_reset_is_deterministic_and_draws_participants(tmp_path):
    env = ArbitrationEnv(**PATHS)
    actions = np.random.default_rng(1).uniform(-1, 1, (200, 1)).astype(np.float32)

    def run(seed):
        out = [env.reset(seed=seed)[0]]
        out += [env.step(a)[0] for a in actions]
        return np.array(out), env.record().measured

    o1, m1 = run(3)
    o2, m2 = run(3)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(m1, m2)
    seen = {
        (env.reset(seed=s)[1]["participant"], env.reset(seed=s)[1]["disturbance"])
        for s in range(12)
    }
    assert len(seen) >= 4  # several participants, disturbance on and off


def test_episode_equals_run_trial_with_the_learned_mode(tmp_path):
    for action in ("delta", "absolute"):
        f = _policy(tmp_path, action)
        mlp = MLP(load_policy(f))
        env = ArbitrationEnv(**PATHS, action=action)
        obs, info = env.reset(seed=11)
        while True:
            a = np.array([mlp(obs.astype(np.float64))], np.float32)
            obs, _, term, trunc, info = env.step(a)
            if term or trunc:
                break
        rec_env = env.record()
        params = sample_participants(5, info["participant_set_seed"])[
            int(info["participant"][1:]) - 1
        ]
        spec = TrialSpec(
            REFERENCE, PLANNED, f"learned:{f}", info["disturbance"], info["trial_seed"]
        )
        rec = run_trial(spec, SimulatedParticipant(params), TaskConfig())
        assert rec.n_ticks == rec_env.n_ticks
        np.testing.assert_allclose(rec.alpha, rec_env.alpha, rtol=0, atol=1e-6)
        np.testing.assert_allclose(rec.measured, rec_env.measured, rtol=0, atol=1e-6)
        assert len(np.unique(rec.alpha)) > 5  # alpha really varied


def test_reward_and_delta_action():
    env = ArbitrationEnv(**PATHS)
    env.reset(seed=0)
    alpha = 0.5
    for a in (1.0, 1.0, -0.5, 3.0, 0.0):
        _, r, _, _, info = env.step(np.array([a], np.float32))
        new = min(max(alpha + 0.05 * min(max(a, -1.0), 1.0), 0.0), 1.0)
        assert info["alpha"] == pytest.approx(new)
        d = _distance(env.task.tool_mm)
        assert r == pytest.approx(
            -W_ERROR * d * 0.01 - W_TIME * 0.01 - W_SMOOTH * abs(new - alpha)
            - W_AUTHORITY * new**2 * 0.01,
            abs=1e-9,
        )  # fmt: skip
        alpha = new
    env = ArbitrationEnv(**PATHS, action="absolute")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([-0.6], np.float32))
    assert info["alpha"] == pytest.approx(0.2)


def test_authority_term_is_the_weighted_integral_of_alpha_squared():
    """Only the authority term on: r = -w_authority * alpha² * dt, alpha = (a + 1) / 2."""
    env = ArbitrationEnv(**PATHS, action="absolute", w_error=0.0, w_time=0.0, w_smooth=0.0,
                         w_authority=2.0)  # fmt: skip
    env.reset(seed=0)
    total = 0.0
    for a, alpha in ((0.5, 0.75), (-1.0, 0.0), (0.25, 0.625)):  # exact in float32
        _, r, _, _, info = env.step(np.array([a], np.float32))
        assert info["alpha"] == pytest.approx(alpha)
        assert r == pytest.approx(-2.0 * alpha**2 * 0.01, abs=1e-12)
        total += r
    assert total == pytest.approx(-2.0 * (0.75**2 + 0.0 + 0.625**2) * 0.01)  # -w * int. alpha²


def test_truncates_at_the_time_limit_and_rejects_bad_settings():
    cfg = dataclasses.replace(TaskConfig(), time_limit_s=0.1)
    env = ArbitrationEnv(**PATHS, config=cfg)
    env.reset(seed=0)
    for _ in range(10):
        *_, term, trunc, _ = env.step(np.zeros(1, np.float32))
    assert trunc and not term
    for kw in (
        {"action": "x"},
        {"max_delta_alpha": 0.0},
        {"w_time": -1.0},
        {"w_authority": float("nan")},
        {"n_participants": 0},
        {"paths": (5,)},
        {"render_mode": "human"},
    ):
        with pytest.raises(ConfigError):
            ArbitrationEnv(**({**PATHS} if "paths" not in kw else {}), **kw)


def _mean_return(policy, n: int = 4) -> float:
    env = ArbitrationEnv(**PATHS)
    total = 0.0
    for i in range(n):
        obs, _ = env.reset(seed=500 + i)
        done = False
        while not done:
            obs, r, term, trunc, _ = env.step(policy(obs))
            total += r
            done = term or trunc
    return total / n


@pytest.mark.slow
def test_ppo_smoke_run_beats_the_random_policy():
    _sb3()
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    torch.set_num_threads(1)
    venv = make_vec_env(ARBITRATION_ENV_ID, n_envs=2, seed=0, env_kwargs=PATHS)
    model = PPO("MlpPolicy", venv, n_steps=256, batch_size=64, seed=0, verbose=0)
    rng = np.random.default_rng(0)
    random_return = _mean_return(lambda o: rng.uniform(-1, 1, 1).astype(np.float32))
    model.learn(4096)
    trained = _mean_return(lambda o: model.predict(o, deterministic=True)[0])
    venv.close()
    assert trained > random_return, (trained, random_return)


def test_rgb_array_is_not_blank():
    env = gymnasium.make(ARBITRATION_ENV_ID, render_mode="rgb_array", **PATHS)
    env.reset(seed=0)
    for _ in range(50):
        env.step(np.ones(1, np.float32))
    img = env.render()
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 20 and img.std() > 10.0
    env.close()
