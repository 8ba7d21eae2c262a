"""IRL end to end on the bundled demonstrations, determinism, and the entropy pitfall."""

import numpy as np
import pytest

from cosurg.demos import load_bundled
from cosurg.errors import ConfigError
from cosurg.lfd import GridMDP, IRLConfig, demo_match, discretise, evaluate_policy, make_irl
from cosurg.lfd.evaluate import convergence_episode, paper_return
from cosurg.lfd.soft_vi import soft_value_iteration


@pytest.fixture(scope="module")
def mdp():
    return GridMDP()


@pytest.mark.parametrize("algo", ["deep", "linear"])
@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_learned_greedy_path_reaches_target_and_matches_demo(mdp, algo, n):
    states = discretise(mdp, load_bundled(n).positions)
    res = make_irl(algo, mdp, IRLConfig(), seed=0).fit(states)
    assert res.reached_target
    assert demo_match(res.path, states) >= 0.9
    assert res.reward.shape == (22**3,) and np.all(np.abs(res.reward) <= 1)
    assert res.q.shape == (22**3, 26) and np.all(np.isfinite(res.q))
    # Early stop: at most `iterations` updates; the last `patience` ones fit the demo.
    assert IRLConfig().patience <= len(res.history) <= IRLConfig().iterations
    assert np.all(res.history.reached[-IRLConfig().patience :])
    np.testing.assert_array_equal(res.history.episode, np.arange(1, len(res.history) + 1))
    assert res.history.reached[-1] and res.history.demo_match[-1] == demo_match(res.path, states)


@pytest.mark.slow
@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_sampled_deep_converges_within_1000_episodes(mdp, n):
    d = load_bundled(n)
    states = discretise(mdp, d.positions)
    res = make_irl("deep", mdp, IRLConfig(estimator="sampled", episodes=1000), seed=0).fit(states)
    s = evaluate_policy(mdp, res, states, d.start)
    assert s.reached_target and s.demo_match >= 0.9
    assert s.convergence_episode < 1000


@pytest.mark.parametrize("estimator", ["exact", "sampled"])
def test_seeded_runs_are_deterministic(mdp, estimator):
    states = discretise(mdp, load_bundled(2).positions)
    cfg = IRLConfig(estimator=estimator, iterations=5, episodes=60)
    a = make_irl("deep", mdp, cfg, seed=7).fit(states)
    b = make_irl("deep", mdp, cfg, seed=7).fit(states)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.reward, b.reward)
    for name in ("episode", "returns", "grad_norm", "demo_match", "reached"):
        np.testing.assert_array_equal(getattr(a.history, name), getattr(b.history, name))


def test_entropy_pitfall_is_real_and_the_step_cost_prevents_it(mdp):
    # Without a step cost a tanh reward (<= 1) plus log 26 of entropy per step makes
    # wandering worth more than finishing: soft values grow without bound.
    target = 0
    r = np.full(mdp.n_states, -1.0)  # the lowest tanh reward
    _, v50, _ = soft_value_iteration(mdp.next_state, r, target, tol=0, max_iters=50)
    _, v100, _ = soft_value_iteration(mdp.next_state, r, target, tol=0, max_iters=100)
    growth = np.delete(v100 - v50, target)
    assert np.min(growth) > 50 * (np.log(26) - 1) * 0.9
    # With the step cost every reward is below -log|A| and the iteration converges.
    cfg = IRLConfig.paper()
    assert isinstance(cfg.reward_scale, float)
    cost = cfg.reward_scale + np.log(26) + cfg.step_margin
    r_max = cfg.reward_scale * 1.0 - cost
    assert r_max + np.log(26) == pytest.approx(-cfg.step_margin)
    _, v, n = soft_value_iteration(mdp.next_state, np.full(mdp.n_states, r_max), target)
    assert n < 2000 and np.all(np.isfinite(v))


def test_eq12_return_match_and_convergence_by_hand():
    demo = [1, 2, 3, 4]
    assert paper_return([1, 2, 9, 4], demo) == 3 - 1
    assert demo_match([1, 2, 9, 4], demo) == pytest.approx(0.75)
    assert convergence_episode([0, 5, 10, 9.8, 10.2, 10]) == 3
    assert convergence_episode([10, 10, 10]) == 1
    assert convergence_episode([0, 0, 5, 0.03]) == 4


def test_bad_config():
    with pytest.raises(ConfigError, match="estimator"):
        IRLConfig(estimator="mc")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="algo"):
        make_irl("tabular", GridMDP())
    with pytest.raises(ConfigError, match="iterations"):
        IRLConfig(iterations=0)
