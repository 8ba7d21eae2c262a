"""learned:FILE: the registry resolves it, the NumPy MLP matches an independent forward
pass, alpha follows the exported policy, bad files give one-line errors, the update
allocates nothing, and an SB3 export computes the policy's own deterministic action."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

from cosurg.control.arbitration import (
    ARBITRATION_FAMILIES,
    ArbitrationConfig,
    check_arbitration_mode,
    is_arbitration_mode,
    make_arbitration,
)
from cosurg.control.learned import (
    MLP,
    N_FEATURES,
    LearnedArbitration,
    features_into,
    load_policy,
    save_policy,
)
from cosurg.errors import ConfigError
from cosurg.task.config import TaskConfig


def _weights(seed: int = 0, hidden: int = 16):
    rng = np.random.default_rng(seed)
    w = [
        rng.normal(size=(hidden, N_FEATURES)) * 0.5,
        rng.normal(size=(hidden, hidden)) * 0.3,
        rng.normal(size=(1, hidden)) * 0.5,
    ]
    b = [rng.normal(size=hidden) * 0.1, rng.normal(size=hidden) * 0.1, np.array([0.2])]
    return w, b


def _forward(x, w, b, act=np.tanh):
    h = x
    for i, (wi, bi) in enumerate(zip(w, b, strict=True)):
        h = wi @ h + bi
        if i < len(w) - 1:
            h = act(h)
    return float(h[0])


def test_registry_resolves_learned_file(tmp_path):
    assert set(ARBITRATION_FAMILIES) == {"learned"}
    f = save_policy(tmp_path / "p.npz", *_weights())
    mode = f"learned:{f}"
    assert check_arbitration_mode(mode) == mode and is_arbitration_mode(mode)
    arb = make_arbitration(ArbitrationConfig(mode=mode))
    assert isinstance(arb, LearnedArbitration) and arb.name == "learned"
    # accepted wherever a mode is validated
    assert TaskConfig().shared_control(mode).arbitration.mode == mode
    for bad in ("learned:", f"learned:{tmp_path / 'missing.npz'}", "learnt:x", "fuzzy", 3):
        assert not is_arbitration_mode(bad)
        with pytest.raises(ConfigError, match="learned|arbitration mode"):
            check_arbitration_mode(bad)


def test_bad_files_name_the_file(tmp_path):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(ConfigError, match="junk.npz"):
        ArbitrationConfig(mode=f"learned:{junk}")
    w, b = _weights()
    w[0] = w[0][:, :5]  # wrong input size
    bad = tmp_path / "bad.npz"
    with pytest.raises(ConfigError, match="layer 0"):
        save_policy(bad, w, b)
    w, b = _weights()
    w[1][0, 0] = np.nan
    with pytest.raises(ConfigError, match="finite"):
        save_policy(tmp_path / "nan.npz", w, b)
    with pytest.raises(ConfigError, match="action"):
        save_policy(tmp_path / "act.npz", *_weights(), action="velocity")
    with pytest.raises(ConfigError, match="not a file"):
        load_policy(tmp_path)


def test_mlp_matches_an_independent_forward_pass(tmp_path):
    w, b = _weights(1)
    rng = np.random.default_rng(2)
    mean, var = rng.normal(size=N_FEATURES), rng.uniform(0.1, 2.0, N_FEATURES)
    for act, fn in (("tanh", np.tanh), ("relu", lambda v: np.maximum(v, 0.0))):
        f = save_policy(
            tmp_path / f"{act}.npz", w, b, activation=act, obs_mean=mean, obs_var=var, clip_obs=2.0
        )
        mlp = MLP(load_policy(f))
        for _ in range(20):
            x = rng.uniform(-1, 1, N_FEATURES)
            xn = np.clip((x - mean) / np.sqrt(var + 1e-8), -2.0, 2.0)
            assert mlp(x) == pytest.approx(_forward(xn, w, b, fn), rel=1e-12, abs=1e-12)


def test_alpha_follows_the_policy_one_tick_behind(tmp_path):
    w, b = _weights(3)
    f = save_policy(
        tmp_path / "p.npz", w, b, max_delta_alpha=0.05, period_s=0.01, time_limit_s=30.0
    )
    arb = make_arbitration(ArbitrationConfig(mode=f"learned:{f}", alpha=0.4))
    alpha = arb.initial_alpha()
    assert alpha == 0.4
    rng = np.random.default_rng(4)
    hist = [(0.0, 0.0, 0.0), (0.0, 0.0, 0.0)]  # (e, l, d) of ticks k-1 and k-2
    for k in range(50):
        e, l, d = rng.uniform(0, 180), rng.uniform(0, 10), rng.uniform(0, 2)
        (e1, l1, d1), (e2, l2, d2) = hist
        x = np.array(
            [
                e1 / 90 - 1,
                l1 / 5 - 1,
                d1 - 1,
                2 * alpha - 1,
                (d1 - d2) / 0.01 / 20,
                (l1 - l2) / 0.01 / 100,
                (e1 - e2) / 0.01 / 1000,
                2 * k * 0.01 / 30 - 1,
            ]
        )
        a = min(max(_forward(np.clip(x, -1, 1), w, b), -1.0), 1.0)
        expected = min(max(alpha + 0.05 * a, 0.0), 1.0)
        alpha = arb.update(alpha, e, l, d)
        assert alpha == pytest.approx(expected, abs=1e-12)
        hist = [(e, l, d), hist[0]]
    # a new trial forgets the history
    assert arb.initial_alpha() == 0.4


def test_alpha_stays_in_bounds_for_every_input(tmp_path):
    w, b = _weights(5)
    b[-1][:] = 50.0  # saturates towards +1
    for action in ("delta", "absolute"):
        f = save_policy(tmp_path / f"{action}.npz", w, b, action=action)
        arb = make_arbitration(ArbitrationConfig(mode=f"learned:{f}", alpha_min=0.1, alpha_max=0.8))
        alpha = arb.initial_alpha()
        bad = [(math.nan, 1.0, 0.1), (math.inf, -math.inf, math.nan), (10.0, 1e300, 0.0)]
        for e, l, d in bad * 30:
            alpha = arb.update(alpha, e, l, d)
            assert 0.1 <= alpha <= 0.8
        assert alpha == 0.8


def test_features_are_clipped_and_nan_safe():
    out = np.zeros(N_FEATURES)
    features_into(out, 0.5, math.nan, 1e9, -1.0, 0.0, 0.0, 0.0, 100.0, 0.01, 30.0)
    assert np.all(np.abs(out) <= 1.0) and np.all(np.isfinite(out))


def test_update_allocates_nothing(tmp_path):
    f = save_policy(tmp_path / "p.npz", *_weights(hidden=64))
    arb = make_arbitration(ArbitrationConfig(mode=f"learned:{f}"))
    alpha = arb.initial_alpha()
    for _ in range(100):
        alpha = arb.update(alpha, 10.0, 1.0, 0.3)
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    tracemalloc.reset_peak()
    for k in range(2000):
        alpha = arb.update(alpha, 10.0 + k % 7, 1.0, 0.3)
    current, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert current - base < 256 and peak - base < 4096


@pytest.mark.slow
def test_sb3_export_computes_the_policys_deterministic_action(tmp_path):
    pytest.importorskip(
        "stable_baselines3",
        reason="stable-baselines3 is not installed: pip install -e '.[rl]' (the cosurg[rl] extra)",
    )
    import torch
    from stable_baselines3 import PPO

    from cosurg.control.learned import export_sb3
    from cosurg.planning import smooth_path
    from cosurg.task.arbitration_env import ArbitrationEnv

    torch.set_num_threads(1)
    u = np.linspace(0.0, 1.0, 41)
    ref = np.stack([15 + 55 * u, 30 + 20 * np.sin(np.pi * u), 15 + 15 * u], axis=1)
    env = ArbitrationEnv(reference_mm=ref, planned_mm=smooth_path(ref))
    model = PPO("MlpPolicy", env, seed=0, device="cpu")
    with torch.no_grad():  # move the weights off their initial values
        for p in model.policy.parameters():
            p.add_(0.3 * torch.randn_like(p))
    f = export_sb3(model, tmp_path / "ppo.npz", env)
    mlp = MLP(load_policy(f))
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = rng.uniform(-1, 1, N_FEATURES).astype(np.float32)
        with torch.no_grad():
            dist = model.policy.get_distribution(torch.as_tensor(x[None]))
            mean = float(dist.distribution.mean[0, 0])
        assert mlp(x.astype(np.float64)) == pytest.approx(mean, abs=1e-5)
        a, _ = model.predict(x, deterministic=True)
        assert float(a[0]) == pytest.approx(min(max(mean, -1.0), 1.0), abs=1e-5)
