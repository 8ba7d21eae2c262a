"""LearnedPolicy and IRLHistory on disk: save/load round trips and bad files."""

import json

import numpy as np
import pytest

from cosurg.errors import DataError
from cosurg.lfd import GridMDP, IRLConfig, IRLHistory, LearnedPolicy, learn
from cosurg.workspace import Grid, Workspace


@pytest.fixture(scope="module")
def done():
    mdp = GridMDP(Grid(Workspace((0, 0, 0), (50, 40, 30)), (6, 5, 4)), connectivity=6)
    line = np.linspace([2.0, 2.0, 2.0], [45.0, 35.0, 25.0], 30)
    return learn(line, "deep", IRLConfig(iterations=6), seed=1, mdp=mdp)


def test_policy_round_trip(tmp_path, done):
    pol = done.policy
    d = pol.save(tmp_path / "deep", done.result.history)
    assert sorted(p.name for p in d.iterdir()) == [
        "demonstrations.npz",
        "history.csv",
        "policy.json",
        "q.npy",
        "reward.npy",
    ]
    assert np.load(d / "reward.npy").shape == (6, 5, 4)
    back = LearnedPolicy.load(d)
    np.testing.assert_array_equal(back.q, pol.q)
    np.testing.assert_array_equal(back.reward, pol.reward)
    assert back.grid == pol.grid and back.connectivity == 6
    assert (back.start_state, back.target_state) == (pol.start_state, pol.target_state)
    assert (back.algo, back.estimator) == ("deep", "exact")
    np.testing.assert_array_equal(back.mdp().next_state, pol.mdp().next_state)
    assert len(back.demos_mm) == 1
    np.testing.assert_array_equal(back.demos_mm[0], pol.demos_mm[0])
    # The parent directory of deep/ (and linear/) loads deep.
    assert LearnedPolicy.load(tmp_path).algo == "deep"


def test_history_csv_round_trip(tmp_path, done):
    h = done.result.history
    p = h.to_csv(tmp_path / "history.csv")
    assert p.read_text().splitlines()[0] == "episode,return,grad_norm,elapsed_s,demo_match,reached"
    back = IRLHistory.from_csv(p)
    assert len(back) == len(h) == 6
    np.testing.assert_array_equal(back.episode, h.episode)
    np.testing.assert_array_equal(back.returns, h.returns)  # eq. (12) returns are integers
    np.testing.assert_allclose(back.grad_norm, h.grad_norm, rtol=1e-5)
    np.testing.assert_allclose(back.elapsed_s, h.elapsed_s, atol=1e-6)
    np.testing.assert_allclose(back.demo_match, h.demo_match, atol=1e-4)
    np.testing.assert_array_equal(back.reached, h.reached)


def test_history_array_round_trip_and_shapes():
    h = IRLHistory(
        episode=[1, 2, 3],
        returns=[-3.0, 1.0, 5.0],
        grad_norm=[0.5, 0.25, 0.125],
        elapsed_s=[0.1, 0.2, 0.3],
        demo_match=[0.2, 0.6, 1.0],
        reached=[False, True, True],
    )
    assert len(h) == 3 and h.episode.dtype == np.int64 and h.reached.dtype == np.bool_
    a = h.to_array()
    np.testing.assert_array_equal(a[:, 5], [0, 1, 1])
    np.testing.assert_array_equal(a[:, 1], [-3, 1, 5])
    back = IRLHistory.from_array(a)
    for name in ("episode", "returns", "grad_norm", "elapsed_s", "demo_match", "reached"):
        np.testing.assert_array_equal(getattr(back, name), getattr(h, name))
    assert len(IRLHistory.empty()) == 0 and IRLHistory.empty().to_array().shape == (0, 6)
    with pytest.raises(ValueError):
        h.returns[0] = 1.0  # read-only
    with pytest.raises(DataError, match=r"\(n, 6\)"):
        IRLHistory.from_array(np.zeros((3, 4)))
    with pytest.raises(DataError, match="grad_norm"):
        IRLHistory([1, 2], [0, 0], [0.0], [0, 0], [0, 0], [0, 0])


def test_bad_policy_directories(tmp_path, done):
    with pytest.raises(DataError, match="no policy.json"):
        LearnedPolicy.load(tmp_path)
    d = done.policy.save(tmp_path / "p")
    meta = json.loads((d / "policy.json").read_text())
    (d / "policy.json").write_text(json.dumps({**meta, "format": "other/9"}))
    with pytest.raises(DataError, match="format"):
        LearnedPolicy.load(d)
    (d / "policy.json").write_text(json.dumps({**meta, "grid_shape": [7, 5, 4]}))
    with pytest.raises(DataError, match="do not match the grid"):
        LearnedPolicy.load(d)
    (d / "policy.json").write_text(json.dumps(meta))
    q = np.load(d / "q.npy")
    q[0, 0] = np.nan
    np.save(d / "q.npy", q)
    with pytest.raises(DataError, match="non-finite"):
        LearnedPolicy.load(d)
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
    with pytest.raises(DataError, match="header"):
        IRLHistory.from_csv(tmp_path / "bad.csv")
