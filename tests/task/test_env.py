"""TrajectoryFollow-v0: check_env (Gymnasium, SB3), vectorisation, seeding, actions,
observation, reward, rendering, and a PPO smoke run against the random policy."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from cosurg.errors import ConfigError
from cosurg.planning import smooth_path
from cosurg.task.config import TaskConfig
from cosurg.task.env import (
    OBS_PARTS,
    OBS_SIZE,
    PATH_SCALE_MM,
    W_ERROR,
    W_PROGRESS,
    W_SUCCESS,
    TrajectoryFollowEnv,
    UnsupportedRenderMode,
)
from cosurg.task.registration import ENV_ID, register
from cosurg.task.trajectory_follow import disturbance_vector, trial_seeds

U = np.linspace(0.0, 1.0, 81)
REFERENCE = np.stack([15.0 + 55.0 * U, 30.0 + 20.0 * np.sin(np.pi * U), 15.0 + 15.0 * U], axis=1)
PLANNED = smooth_path(REFERENCE)
PATHS = {"reference_mm": REFERENCE, "planned_mm": PLANNED}


def _sb3():
    return pytest.importorskip(
        "stable_baselines3",
        reason="stable-baselines3 is not installed: pip install -e '.[rl]' (the cosurg[rl] extra)",
    )


def _env(mode: str = "auto", disturbance: bool = True, **kw) -> TrajectoryFollowEnv:
    return TrajectoryFollowEnv(mode=mode, disturbance=disturbance, **PATHS, **kw)


def _distance_and_s(p: np.ndarray, pts: np.ndarray) -> tuple[float, float]:
    """Distance to the polyline and the arc length of the closest point (first minimum)."""
    a, d = pts[:-1], np.diff(pts, axis=0)
    t = np.clip(np.einsum("ij,ij->i", p - a, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
    dist = np.linalg.norm(a + t[:, None] * d - p, axis=1)
    j = int(np.argmin(dist))
    seg = np.linalg.norm(d, axis=1)
    return float(dist[j]), float(np.concatenate([[0.0], np.cumsum(seg)])[j] + t[j] * seg[j])


def _no_warnings(fn, *args, **kw) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fn(*args, **kw)
    assert [str(w.message) for w in caught] == []


@pytest.mark.slow
def test_gymnasium_check_env_with_every_render_mode_and_no_warning():
    register()
    env = gymnasium.make(ENV_ID, render_mode="rgb_array", renderer="matplotlib", **PATHS)
    _no_warnings(check_env, env.unwrapped)  # also makes the env in "human" (viser)
    env.close()
    for mode in ("none", "simple"):
        env = gymnasium.make(ENV_ID, mode=mode, **PATHS)
        _no_warnings(check_env, env.unwrapped, skip_render_check=True)
        env.close()


def test_sb3_check_env_with_no_warning():
    _sb3()
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    for obs in ("box", "dict"):
        env = gymnasium.make(ENV_ID, observation=obs, **PATHS)
        _no_warnings(sb3_check_env, env.unwrapped, warn=True)
        env.close()


@pytest.mark.slow
def test_make_vec_env_with_no_kwargs_and_subproc():
    _sb3()
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    venv = make_vec_env(ENV_ID, n_envs=4)  # bundled path 1, SB3 asks for render_mode="rgb_array"
    obs = venv.reset()
    assert obs.shape == (4, OBS_SIZE) and obs.dtype == np.float32
    obs, rew, done, info = venv.step(np.zeros((4, 3), np.float32))
    assert rew.shape == (4,) and np.all(np.isfinite(rew)) and not done.any()
    venv.close()
    # a fresh worker process registers the envs by importing cosurg: "cosurg:ID"
    sub_id = f"cosurg:{ENV_ID}"
    venv = make_vec_env(sub_id, n_envs=2, vec_env_cls=SubprocVecEnv, env_kwargs=PATHS, seed=3)
    first = venv.reset()
    steps = [venv.step(np.full((2, 3), 0.5, np.float32))[0] for _ in range(5)]
    venv.close()
    venv = make_vec_env(sub_id, n_envs=2, vec_env_cls=SubprocVecEnv, env_kwargs=PATHS, seed=3)
    np.testing.assert_array_equal(venv.reset(), first)
    for s in steps:
        np.testing.assert_array_equal(venv.step(np.full((2, 3), 0.5, np.float32))[0], s)
    venv.close()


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
    actions = np.random.default_rng(0).uniform(-1, 1, (400, 3)).astype(np.float32)
    env = _env()
    first = _rollout(env, 5, actions)
    _assert_same(first, _rollout(env, 5, actions))
    _assert_same(first, _rollout(_env(), 5, actions))
    rng, _ = trial_seeds(5)
    np.testing.assert_array_equal(env.record().disturbance_vector_mm, disturbance_vector(rng, 10))
    other = _rollout(env, 6, actions)
    assert not np.array_equal(other[-1][0], first[-1][0])


def test_relative_action_moves_the_hand_by_the_max_speed_and_never_jams():
    env = _env("none", disturbance=False)
    obs, info = env.reset(seed=0)
    step = env.max_hand_step_mm
    assert step == pytest.approx(50.0 * 0.01)
    start = REFERENCE[0]
    a = np.array([1.0, -0.5, 0.25], np.float32)
    obs, *_, info = env.step(a)
    np.testing.assert_allclose(info["hand_mm"], start + step * a, atol=1e-12)
    np.testing.assert_allclose(info["tool_mm"], start + step * a, atol=1e-9)  # alpha = 0
    np.testing.assert_allclose(obs[15:18], a, atol=1e-6)  # hand_step part
    # beyond [-1, 1] the action is clipped
    obs, *_, info2 = env.step(np.array([5.0, 0.0, 0.0], np.float32))
    assert info2["hand_mm"][0] == pytest.approx(info["hand_mm"][0] + step)
    # Push +x far past the wall (x = 100 mm): the hand is not clipped, the tool stops at it.
    for _ in range(300):
        *_, info = env.step(np.array([1.0, 0.0, 0.0], np.float32))
    hand_x = start[0] + step * 302
    assert info["hand_mm"][0] == pytest.approx(hand_x)
    assert hand_x > 100.0 + 50.0 and info["tool_mm"][0] == pytest.approx(100.0, abs=1e-9)
    # The first motion back moves the tool off the wall: nothing is jammed.
    *_, info = env.step(np.array([-1.0, 0.0, 0.0], np.float32))
    assert info["tool_mm"][0] == pytest.approx(100.0 - step, abs=1e-9)


def test_no_jam_with_shared_control_when_the_hand_passes_the_wall():
    # alpha = 0.5: the tool lags the hand (half its motion), so the hand reaches the wall
    # first; a clipped hand would stop the tool there, an unbounded one keeps moving it.
    env = _env("simple", disturbance=False)
    env.reset(seed=0)
    xs = []
    for _ in range(400):
        *_, info = env.step(np.array([1.0, 0.0, 0.0], np.float32))
        xs.append((info["hand_mm"][0], info["tool_mm"][0]))
    xs = np.array(xs)
    after = xs[xs[:, 0] > 100.0, 1]
    assert len(after) > 10 and after[0] < 99.0  # the tool is short of the wall then
    assert after[-1] > after[0] + 1.0  # and it goes on moving towards it


def test_observation_parts_match_independent_values():
    env = _env("auto", disturbance=False)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (OBS_SIZE,) and obs.dtype == np.float32
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([100.0, 100.0, 70.0])
    parts = dict(
        zip(
            [k for k, _ in OBS_PARTS],
            np.split(obs, np.cumsum([n for _, n in OBS_PARTS])[:-1]),
            strict=True,
        )
    )
    np.testing.assert_allclose(
        parts["tool"], 2 * (REFERENCE[0] - (lo + hi) / 2) / (hi - lo), atol=1e-6
    )
    np.testing.assert_allclose(
        parts["to_target"], (REFERENCE[-1] - REFERENCE[0]) / (hi - lo), atol=1e-6
    )
    t0 = (REFERENCE[1] - REFERENCE[0]) / np.linalg.norm(REFERENCE[1] - REFERENCE[0])
    np.testing.assert_allclose(parts["tangent"], t0, atol=1e-6)
    np.testing.assert_allclose(parts["to_path"], 0.0, atol=1e-6)
    assert parts["alpha"][0] == pytest.approx(0.0)  # auto starts at alpha = 0.5
    np.testing.assert_array_equal(parts["rule_set"], 0.0)  # no rule set before a tick
    assert parts["time"][0] == -1.0 and parts["progress"][0] == pytest.approx(-1.0)
    for _ in range(20):
        obs, _, _, _, info = env.step(np.array([0.3, 0.2, 0.1], np.float32))
    parts = dict(
        zip(
            [k for k, _ in OBS_PARTS],
            np.split(obs, np.cumsum([n for _, n in OBS_PARTS])[:-1]),
            strict=True,
        )
    )
    d, s = _distance_and_s(info["tool_mm"], REFERENCE)
    L = np.linalg.norm(np.diff(REFERENCE, axis=0), axis=1).sum()
    assert parts["progress"][0] == pytest.approx(2 * s / L - 1, abs=1e-5)
    assert np.linalg.norm(parts["to_path"]) * PATH_SCALE_MM == pytest.approx(d, abs=1e-4)
    assert parts["alpha"][0] == pytest.approx(2 * info["alpha"] - 1, abs=1e-6)
    assert parts["rule_set"][info["rule"]] == 1.0 and parts["rule_set"].sum() == 1.0
    assert parts["time"][0] == pytest.approx(2 * 0.2 / 30.0 - 1, abs=1e-6)
    np.testing.assert_allclose(
        parts["hand_offset"], (info["hand_mm"] - info["tool_mm"]) / (hi - lo), atol=1e-6
    )
    # the Dict option holds the same values
    denv = _env("auto", disturbance=False, observation="dict")
    dobs, _ = denv.reset(seed=0)
    for _ in range(20):
        dobs, *_ = denv.step(np.array([0.3, 0.2, 0.1], np.float32))
    for k, v in parts.items():
        np.testing.assert_array_equal(dobs[k], v)


def test_absolute_action_maps_onto_the_grown_workspace():
    env = _env("none", disturbance=False, action="absolute")
    env.reset(seed=0)
    *_, info = env.step(np.array([0.0, 0.0, 0.0], np.float32))
    np.testing.assert_allclose(info["hand_mm"], [50.0, 50.0, 35.0])
    *_, info = env.step(np.array([1.0, -1.0, 1.0], np.float32))
    np.testing.assert_allclose(info["hand_mm"], [200.0, -100.0, 140.0])


def test_nan_action_keeps_the_hand_coordinate():
    env = _env("none", disturbance=False)
    env.reset(seed=0)
    *_, info = env.step(np.array([1.0, 1.0, 1.0], np.float32))
    h = info["hand_mm"]
    obs, reward, term, trunc, info = env.step(np.array([np.nan, -1.0, np.nan]))
    np.testing.assert_allclose(info["hand_mm"], h + [0.0, -0.5, 0.0])
    assert np.all(np.isfinite(obs)) and np.isfinite(reward) and not term and not trunc


def test_reward_is_progress_minus_integrated_error_plus_success():
    env = _env("none", disturbance=False)
    env.reset(seed=0)
    L = np.linalg.norm(np.diff(REFERENCE, axis=0), axis=1).sum()
    p0 = 0.0
    for a in ([1.0, 0.0, 1.0], [0.5, 1.0, -1.0], [1.0, 1.0, 0.0]):
        _, reward, _, _, info = env.step(np.array(a, np.float32))
        d, s = _distance_and_s(info["tool_mm"], REFERENCE)
        assert reward == pytest.approx(W_PROGRESS * (s / L - p0) - W_ERROR * d * 0.01, abs=1e-9)
        assert info["distance_to_path_mm"] == pytest.approx(d, abs=1e-9)
        p0 = s / L
    env = _env("none", disturbance=False, reward="path_error")
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.array([0.0, 0.0, 1.0], np.float32))
    assert reward == pytest.approx(-_distance_and_s(info["tool_mm"], REFERENCE)[0], abs=1e-9)


def _tracker(env: TrajectoryFollowEnv, seed: int, lookahead: int = 8):
    """A closed-loop operator: aim a few samples ahead of the closest reference point."""
    obs, info = env.reset(seed=seed)
    total = 0.0
    while True:
        tool = info["tool_mm"]
        i = int(np.argmin(np.linalg.norm(REFERENCE - tool, axis=1)))
        aim = REFERENCE[min(i + lookahead, len(REFERENCE) - 1)]
        a = np.clip((aim - tool) / env.max_hand_step_mm, -1, 1).astype(np.float32)
        obs, r, term, trunc, info = env.step(a)
        total += r
        if term or trunc:
            return term, trunc, info, total


def test_terminates_on_success_with_the_bonus_and_truncates_at_the_limit():
    env = _env("none", disturbance=True)
    term, trunc, info, total = _tracker(env, 0)
    assert term and not trunc and info["success"]
    assert np.linalg.norm(info["tool_mm"] - REFERENCE[-1]) <= 1.0
    ds = [_distance_and_s(p, REFERENCE)[0] for p in env.record().measured]
    expected = W_PROGRESS * info["progress"] - W_ERROR * 0.01 * sum(ds) + W_SUCCESS
    assert total == pytest.approx(expected, abs=1e-6)
    cfg = dataclasses.replace(TaskConfig(), time_limit_s=0.2)
    env = _env("none", disturbance=False, config=cfg)
    env.reset(seed=0)
    for k in range(20):
        *_, term, trunc, _ = env.step(np.zeros(3, np.float32))
        assert not term and trunc == (k == 19)


def _not_blank(img: np.ndarray) -> None:
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8
    colours = np.unique(img.reshape(-1, 3), axis=0)
    assert len(colours) > 20 and img.std() > 10.0


def test_rgb_array_matplotlib_draws_the_task():
    env = _env("auto", render_mode="rgb_array", renderer="matplotlib")
    env.reset(seed=0)
    first = env.render()
    _not_blank(first)
    for _ in range(100):
        env.step(np.array([1.0, 1.0, 0.5], np.float32))
    second = env.render()
    _not_blank(second)
    assert np.mean(np.any(first != second, axis=2)) > 0.001  # the trail and tool moved
    # the red tool marker is where the tool is: red pixels exist
    red = (second[..., 0] > 180) & (second[..., 1] < 80) & (second[..., 2] < 80)
    assert red.sum() > 20
    env.close()


@pytest.mark.slow
def test_rgb_array_mujoco_draws_the_arm():
    env = _env("auto", render_mode="rgb_array", renderer="mujoco")
    env.reset(seed=0)
    try:
        img = env.render()
    except ConfigError as err:
        pytest.skip(f"no offscreen OpenGL for MuJoCo here: {err}")
    _not_blank(img)
    for _ in range(100):
        env.step(np.array([1.0, 0.0, 0.0], np.float32))
    assert np.any(env.render() != img)  # the arm moved
    env.close()


def test_human_render_serves_the_viewer_on_loopback():
    pytest.importorskip("viser", reason="viser not installed: human mode uses matplotlib")
    env = _env("auto", render_mode="human")
    env.reset(seed=0)
    env.step(np.zeros(3, np.float32))
    assert env.render() is None
    assert env.viewer_url is not None and env.viewer_url.startswith("http://127.0.0.1:")
    env.close()


def test_unsupported_render_mode_raises_gymnasiums_error():
    with pytest.raises(gymnasium.error.UnsupportedMode, match="render_mode"):
        _env(render_mode="ansi")
    with pytest.raises(UnsupportedRenderMode):
        _env(render_mode="rgb")
    env = _env()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_bad_options_raise_config_errors():
    for kw in (
        {"action": "velocity"},
        {"observation": "image"},
        {"reward": "x"},
        {"renderer": "vtk"},
        {"max_hand_speed_mm_s": 0.0},
    ):
        with pytest.raises(ConfigError):
            _env(**kw)


def test_import_is_light():
    code = (
        "import sys, cosurg.task; cosurg.task.register_envs(); "
        "print(sorted(m for m in ('mujoco', 'matplotlib', 'scipy', 'cosurg.task.env', "
        "'cosurg.task.arbitration_env', 'cosurg.task.trajectory_follow', 'cosurg.control') "
        "if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_trial_keyword_is_deprecated_for_path():
    with pytest.warns(DeprecationWarning, match="path="):
        env = gymnasium.make(ENV_ID, trial=2, disturbance=False, mode="none").unwrapped
    try:
        np.testing.assert_array_equal(
            env.task.reference_mm,
            gymnasium.make(
                ENV_ID, path=2, disturbance=False, mode="none"
            ).unwrapped.task.reference_mm,
        )
    finally:
        env.close()


def _mean_return(policy, n: int = 4) -> float:
    env = _env(
        "none", disturbance=False, config=dataclasses.replace(TaskConfig(), time_limit_s=2.0)
    )
    total = 0.0
    for i in range(n):
        obs, _ = env.reset(seed=100 + i)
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
    cfg = dataclasses.replace(TaskConfig(), time_limit_s=2.0)
    kw = {"mode": "none", "disturbance": False, "config": cfg, **PATHS}
    venv = make_vec_env(ENV_ID, n_envs=2, seed=0, env_kwargs=kw)
    model = PPO("MlpPolicy", venv, n_steps=256, batch_size=64, seed=0, verbose=0)
    rng = np.random.default_rng(0)
    random_return = _mean_return(lambda o: rng.uniform(-1, 1, 3).astype(np.float32))
    model.learn(6144)
    trained = _mean_return(lambda o: model.predict(o, deterministic=True)[0])
    venv.close()
    assert trained > random_return + 1.0, (trained, random_return)
