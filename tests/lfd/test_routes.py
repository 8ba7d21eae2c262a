"""Issue 10: LfD reproduces the demonstrated route, whatever its shape.

Generated demonstrations (:mod:`cosurg.demos.shapes`) with length/distance ratios
up to 6: both algorithms, defaults only, must reach the target, visit >= 95 % of
the demonstrated cells, and give a smoothed planned path within 0.3 mm (mean) and
0.8 mm (max) of the demonstration. A few representative shapes run in the normal
suite; every family runs in the slow one.
"""

import numpy as np
import pytest

from cosurg.demos import load_bundled
from cosurg.demos.shapes import (
    FAMILIES,
    MIN_GAP_MM,
    approach,
    family,
    helix,
    joint,
    random_curve,
    ratio,
    spiral,
    uturn,
    zigzag,
)
from cosurg.errors import ConfigError, DataError
from cosurg.lfd import (
    GridMDP,
    IRLConfig,
    discretise,
    learn,
    learn_joint,
    make_irl,
    reproduction_error,
)
from cosurg.lfd.irl import detour_need, resolve_reward_scale
from cosurg.lfd.mdp import check_memory, estimated_bytes
from cosurg.planning import plan_path
from cosurg.workspace import Grid


def _check_route(positions, algo, name=""):
    done = learn(positions, algo)
    s = done.summary
    plan = plan_path(done.policy, positions[0], positions[-1])
    mean, mx = reproduction_error(plan.smooth_mm, positions)
    assert s.reached_target and plan.reached, f"{name} {algo}: target not reached"
    assert s.demo_match >= 0.95, f"{name} {algo}: demo_match {s.demo_match:.2f}"
    assert mean <= 0.3 and mx <= 0.8, f"{name} {algo}: reproduction {mean:.2f}/{mx:.2f} mm"
    return done, mean, mx


@pytest.mark.parametrize("algo", ["deep", "linear"])
@pytest.mark.parametrize("shape", ["helix1", "uturn40"])
def test_detours_are_reproduced_under_the_defaults(shape, algo):
    d = {"helix1": lambda: helix(1.0), "uturn40": lambda: uturn(40.0)}[shape]()
    assert ratio(d) > 5.5  # the shape is the detour the issue is about
    _check_route(d.positions, algo)


SHAPES = [d for f in FAMILIES for d in family(f).values() if ratio(d) <= 6.0]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "algo"), [(d.name, a) for d in SHAPES for a in ("deep", "linear")]
)
def test_every_generated_shape_up_to_ratio_6(name, algo):
    d = next(d for d in SHAPES if d.name == name)
    _check_route(d.positions, algo, name)


@pytest.mark.parametrize("n", [1, 4])
def test_bundled_paths_are_reproduced_below_a_third_of_a_mm(n):
    d = load_bundled(n)
    _, mean, mx = _check_route(d.positions, "deep")
    # The cell centres alone lie about 1 mm off (issue 10: 1.05-1.25 mm at 22^3).
    plain = plan_path(
        learn(d.positions, "linear").policy, d.start, d.target, fit_demonstrations=False
    )
    assert reproduction_error(plain.smooth_mm, d.positions)[0] > 3 * mean


def test_paper_settings_keep_the_old_formulation():
    # Fixed beta = 5 cannot pay for the U-turn's detour: the shortcut wins (issue 10).
    d = uturn(40.0)
    s = learn(d.positions, "linear", IRLConfig.paper()).summary
    assert s.reached_target and s.demo_match < 0.5 and s.reward_scale == 5.0


def test_auto_reward_scale_by_hand():
    mdp = GridMDP(Grid(shape=(10, 10, 10)))
    g = mdp.grid
    # A U on the grid: 8 cells out along x, up 3 in y, 8 back. Cells 0 and the last
    # are 3 moves apart and 18 apart along the path: need = (18 - 3) / (2 * 2).
    out = [(i, 0, 0) for i in range(8)]
    up = [(7, j, 0) for j in (1, 2)]
    back = [(i, 3, 0) for i in range(7, -1, -1)]
    states = g.ravel(np.array(out + up + back))
    assert len(states) == 18
    need = detour_need(mdp, states)
    # every pair (i, j) with d >= 2: the ends give (17 - 3) / 4 = 3.5, the largest
    assert need == pytest.approx(3.5)
    beta = resolve_reward_scale(mdp, [states], IRLConfig())
    assert beta == pytest.approx(2.0 * (np.log(26) + 1.0) * 3.5)
    straight = g.ravel(np.array([(i, 0, 0) for i in range(10)]))
    assert detour_need(mdp, straight) == 0.0
    assert resolve_reward_scale(mdp, [straight], IRLConfig()) == 5.0
    assert resolve_reward_scale(mdp, [states], IRLConfig(reward_scale=7.0)) == 7.0


def test_joint_learning_and_disagreeing_ends():
    a = helix(1.0).positions
    b = a.copy()
    b[:300] += np.linspace([0.0, 5.0, 0.0], [0.0, 0.0, 0.0], 300)  # another start
    b[-1] += [1.0, 0.0, 0.0]
    done = learn_joint([a, b], "linear")
    assert len(done.per_demo) == 2 and len(done.demos_mm) == 2
    target = (a[-1] + b[-1]) / 2
    np.testing.assert_allclose(done.demos_mm[0][-1], target)
    np.testing.assert_allclose(done.demos_mm[1][-1], target)
    for s in done.per_demo:
        assert s.reached_target and s.demo_match >= 0.9
    assert done.summary.demo_match == min(s.demo_match for s in done.per_demo)
    far = a.copy()
    far[-1] += [0.0, 0.0, 15.0]
    with pytest.raises(DataError, match="second"):
        learn_joint([a, far], "linear", names=["first", "second"])


def test_memory_estimate_is_checked_before_allocating():
    g = Grid(shape=(96, 96, 96))
    assert estimated_bytes(g, 26) == 96**3 * (26 * 80 + 16 * 4 * 8 + 80)
    with pytest.raises(ConfigError, match=r"grid 96x96x96 \(884,736 cells\).*GB"):
        check_memory(g, 26, available=10**9)
    check_memory(g, 26, available=10**10)
    with pytest.raises(ConfigError, match="100000x100000x100000"):
        GridMDP(Grid(shape=(100000, 100000, 100000)))


def test_deep_learns_the_spiral_whose_shortcut_shares_its_ends():
    # Its inner turns are 3.4 cells apart across a 60-cell loop: beta ~ 94, and the
    # first soft-optimal paths are ~4x shorter than the demonstration. Scaling E[mu]
    # to the demonstration's length (the former fix) made the shared start, end and
    # followed cells look over-visited: match 0.2-0.56 after 80 updates. Projecting
    # the length out of the gradient matches it (see cosurg.lfd.irl).
    d = spiral(1.5)
    st = discretise(GridMDP(), d.positions)
    assert resolve_reward_scale(GridMDP(), [st], IRLConfig()) > 60
    s = learn(d.positions, "deep").summary
    assert s.reached_target and s.demo_match >= 0.95


@pytest.mark.parametrize("seed", [0, 1])
def test_deep_joint_learning_from_different_starts_is_seeded(seed):
    # A helix and the same task approached from 15 mm away: one reward, each greedy
    # path from its own start follows its own demonstration. Seed 0 stopped early at
    # match 1.0 and returned the reward after one more update, which cut the first
    # demonstration (0.24): an early stop returns the reward it checked.
    h = helix(1.0)
    demos = [h.positions, approach(h, h.start + [15.0, 0.0, 0.0], 20.0).positions]
    a = learn_joint(demos, "deep", seed=seed)
    for s in a.per_demo:
        assert s.reached_target and s.demo_match >= 0.95
    h_ = a.result.history
    assert h_.reached[-1] and h_.demo_match[-1] == a.summary.demo_match
    if seed == 0:
        b = learn_joint(demos, "deep", seed=seed)
        np.testing.assert_array_equal(a.result.q, b.result.q)


@pytest.mark.parametrize("n", [2, 3])
def test_the_paper_rows_do_not_move(n):
    # Fig. 6 uses the sampled estimator on the bundled paths: under the new defaults
    # it is the same run as under the paper's formulation (beta resolves to 5 there,
    # the sampled step size stays 0.05).
    mdp = GridMDP()
    st = discretise(mdp, load_bundled(n).positions)
    new = make_irl("deep", mdp, IRLConfig(estimator="sampled", episodes=60), seed=1).fit(st)
    old = make_irl("deep", mdp, IRLConfig.paper(estimator="sampled", episodes=60), seed=1).fit(st)
    assert new.reward_scale == old.reward_scale == 5.0
    np.testing.assert_array_equal(new.q, old.q)
    np.testing.assert_array_equal(new.history.returns, old.history.returns)
    assert IRLConfig().step_size == 0.1 and IRLConfig(estimator="sampled").step_size == 0.05


def _check_joint(demos, algo, seed, config=None):
    done = learn_joint([d.positions for d in demos], algo, config, seed=seed)
    return [(round(s.demo_match, 2), s.reached_target) for s in done.per_demo]


def test_joint_family_meets_the_demonstration_at_a_junction():
    h = helix(1.0)
    demos = joint(h, 3, seed=4)
    assert len({tuple(d.start) for d in demos}) == 3
    for d in demos[1:]:
        np.testing.assert_allclose(d.target, h.target)
        assert 10.0 <= np.linalg.norm(d.start - h.start) <= 25.0
        # a line up to where it joins the helix, then the helix; the line keeps
        # clear of the helix but for the 45-degree cone about its join (to the
        # 1 mm sampling that the generator checks at)
        q = d.positions[::5]
        off = np.linalg.norm(q[:, None] - h.positions[None], axis=-1).min(1)
        k = int(np.flatnonzero(off < 0.1)[0])
        assert np.all(off[k:] < 0.1)
        t = np.linalg.norm(q[:k] - q[k], axis=1)
        assert np.all(off[:k] >= np.minimum(MIN_GAP_MM, 0.7 * t) - 0.5)


@pytest.mark.parametrize("case", ["issue", "uturn40"])
def test_deep_joint_learning_reproduces_each_start(case):
    # Both ended with one demonstration cut (match 0.12 and 0.09): its cells were
    # dragged to g = -1 by the shared layers, where the tanh passed them no gradient
    # (see cosurg.lfd.irl, "Deep IRL at the tanh's bound").
    if case == "issue":  # a 25 mm U-turn and an approach from 15 mm away, seed 0
        u = uturn(25.0)
        demos, seed = [u, approach(u, u.start + [15.0, 0.0, 0.0], 20.0)], 0
    else:
        demos, seed = joint(uturn(40.0), 2, seed=2), 1
    for m, reached in _check_joint(demos, "deep", seed):
        assert reached and m >= 0.95


JOINT = [
    (uturn(25.0), 2), (uturn(40.0), 3), (helix(1.0), 2), (helix(2.0), 3),
    (spiral(1.5), 2), (zigzag(3), 3), (random_curve(3.0, seed=2), 2),
    (random_curve(6.0, seed=5), 3),
]  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["deep", "linear"])
def test_generated_joint_families_over_seeds(algo):
    # 2-3 demonstrations from different starts per route, a different family and
    # net seed each: every greedy path from its own start follows its own route.
    bad = []
    for k, (base, n) in enumerate(JOINT):
        per = _check_joint(joint(base, n, seed=50 + k), algo, seed=k % 3)
        if not all(r and m >= 0.95 for m, r in per):
            bad.append((base.name, n, per))
    assert not bad
    if algo == "deep":  # without the inward slope (the exact gradient), it fails
        cfg = IRLConfig(inward_slope=False)
        per = _check_joint(joint(uturn(40.0), 2, seed=2), "deep", 1, cfg)
        assert min(m for m, _ in per) < 0.5
