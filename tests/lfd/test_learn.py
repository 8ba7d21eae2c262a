"""The LfD pipeline: learn() and evaluate_policy() against values computed here."""

import json
from dataclasses import replace

import numpy as np
import pytest

from cosurg.errors import DataError
from cosurg.lfd import (
    GridMDP,
    IRLConfig,
    IRLSummary,
    discretise,
    evaluate_policy,
    greedy_rollout,
    learn,
    start_states,
)
from cosurg.workspace import Grid

# The keys of summary.json before IRLSummary existed: files stay compatible.
SUMMARY_KEYS = [
    "success_rate",
    "reached_target",
    "demo_match",
    "return",
    "convergence_episode",
    "estimator",
    "wall_s",
    "updates",
    "demo_cells",
]


@pytest.fixture(scope="module")
def mdp():
    return GridMDP(Grid(shape=(10, 10, 8)))


@pytest.fixture(scope="module")
def bent():
    # An L-shaped demonstration: 60 mm along x, then 60 mm along y.
    s = np.linspace(0, 1, 80)[:, None]
    leg1 = np.array([15.0, 15.0, 35.0]) + s * [60.0, 0, 0]
    leg2 = np.array([75.0, 15.0, 35.0]) + s * [0, 60.0, 0]
    return np.vstack([leg1, leg2[1:]])


@pytest.mark.parametrize("algo", ["deep", "linear"])
def test_learn_summary_is_the_evaluation_recomputed_by_hand(mdp, bent, algo):
    cfg = IRLConfig(iterations=25, patience=0)
    done = learn(bent, algo, cfg, seed=3, mdp=mdp)
    states = discretise(mdp, bent)
    np.testing.assert_array_equal(done.demo_states, states)
    res, s = done.result, done.summary
    assert isinstance(s, IRLSummary) and s.algo == algo and s.estimator == "exact"
    # Path, match and return by hand from the greedy policy.
    path, reached = greedy_rollout(mdp.next_state, res.q, int(states[0]), int(states[-1]), 200)
    np.testing.assert_array_equal(res.path, path)
    on = np.array([c in set(states.tolist()) for c in path])
    assert s.paper_return == on.sum() - (~on).sum()
    assert s.demo_match == pytest.approx(np.mean([c in set(path.tolist()) for c in states]))
    assert s.reached_target == reached == (path[-1] == states[-1])
    # Success rate by a scalar loop over the same seeded starts.
    starts = start_states(mdp, bent[0], 200, seed=3)
    pol = res.q.argmax(1)
    hits = 0
    for st in starts.tolist():
        for _ in range(200):
            if st == states[-1]:
                break
            st = int(mdp.next_state[st, pol[st]])
        hits += st == states[-1]
    assert s.success_rate == pytest.approx(hits / 200)
    assert s.updates == len(res.history) == 25 and s.demo_cells == len(states)
    assert s.wall_s == res.wall_s > 0
    # The policy is the same run.
    pol_obj = done.policy
    assert (pol_obj.start_state, pol_obj.target_state) == (states[0], states[-1])
    np.testing.assert_array_equal(pol_obj.q, res.q)
    np.testing.assert_array_equal(pol_obj.reward, res.reward)
    assert (pol_obj.algo, pol_obj.estimator) == (algo, "exact")
    # It learns this easy route.
    assert s.reached_target and s.demo_match >= 0.9


def test_summary_dict_keeps_the_json_keys_and_round_trips(mdp, bent):
    s = learn(bent, "linear", IRLConfig(iterations=5), mdp=mdp).summary
    d = s.to_dict()
    assert list(d)[: len(SUMMARY_KEYS)] == SUMMARY_KEYS  # then issue 10's additions
    assert list(d)[len(SUMMARY_KEYS) :] == ["reward_scale", "repro_mean_mm", "repro_max_mm", "ok"]
    assert d["ok"] is s.ok and d["repro_mean_mm"] is None
    good = replace(s, reached_target=True, demo_match=0.95)
    assert good.ok and good.problems() == []
    bad = good.with_reproduction(1.5, 3.0)
    assert not bad.ok and bad.problems() == [
        "reproduction error 3.00 mm > 1.0 mm (max; mean 1.50 mm)"
    ]
    assert good.with_reproduction(0.2, 0.5).ok
    corner = good.with_reproduction(0.26, 2.7)  # right on average, one corner cut by 2.7 mm
    assert corner.problems() == ["reproduction error 2.70 mm > 1.0 mm (max; mean 0.26 mm)"]
    assert not good.with_reproduction(0.2, float("nan")).ok
    assert replace(good, demo_match=0.85).problems() == ["demo_match 0.85 < 0.9"]
    assert d["return"] == s.paper_return
    back = IRLSummary.from_dict("linear", json.loads(json.dumps(d)))
    assert back == s
    with pytest.raises(DataError, match="demo_cells"):
        IRLSummary.from_dict("linear", {k: v for k, v in d.items() if k != "demo_cells"})


def test_evaluate_policy_uses_the_history_returns(mdp, bent):
    done = learn(bent, "deep", IRLConfig(iterations=12), mdp=mdp)
    s = evaluate_policy(mdp, done.result, done.demo_states, bent[0])
    r = done.result.history.returns
    # convergence episode by hand: first episode after which |r - r[-1]| stays in the band
    band = 0.05 * max(abs(r[-1]), 1.0)
    last_out = max([i for i in range(len(r)) if abs(r[i] - r[-1]) > band], default=-1)
    assert s.convergence_episode == last_out + 2
    assert s == done.summary  # same seed, same evaluation


def test_learn_is_deterministic_per_seed(mdp, bent):
    a = learn(bent, "deep", IRLConfig(iterations=4), seed=5, mdp=mdp)
    b = learn(bent, "deep", IRLConfig(iterations=4), seed=5, mdp=mdp)
    c = learn(bent, "deep", IRLConfig(iterations=4), seed=6, mdp=mdp)
    np.testing.assert_array_equal(a.result.reward, b.result.reward)
    assert not np.array_equal(a.result.reward, c.result.reward)
