import numpy as np
import pytest

from cosurg.demos import load_bundled
from cosurg.errors import ConfigError
from cosurg.lfd.mdp import GridMDP, discretise, greedy_reaches, greedy_rollout, neighbour_moves
from cosurg.workspace import Grid, Workspace


def test_neighbour_table_shape_and_edges():
    mdp = GridMDP()
    assert mdp.next_state.shape == (22**3, 26)
    assert mdp.next_state.nbytes < 3e6  # a table, not a dense transition array
    g = mdp.grid
    ijk = g.unravel(np.arange(g.n_states))
    for a, move in enumerate(mdp.actions):
        dest = ijk + move
        inside = np.all((dest >= 0) & (dest < 22), axis=1)
        expect = np.where(inside, g.ravel(np.clip(dest, 0, 21)), np.arange(g.n_states))
        np.testing.assert_array_equal(mdp.next_state[:, a], expect)
    corner = g.ravel([0, 0, 0])
    assert (mdp.next_state[corner] == corner).sum() == 26 - 7


def test_six_neighbour_option():
    assert len(neighbour_moves(6)) == 6
    assert np.all(np.abs(neighbour_moves(6)).sum(1) == 1)
    with pytest.raises(ConfigError):
        neighbour_moves(8)


@pytest.mark.parametrize("conn", [26, 6])
@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_discretised_demo_has_no_skips_repeats_or_loops(n, conn):
    mdp = GridMDP(connectivity=conn)
    d = load_bundled(n)
    path = discretise(mdp, d.positions)
    cells = mdp.grid.unravel(path)
    step = np.abs(np.diff(cells, axis=0))
    if conn == 26:
        assert np.all(step.max(1) == 1)
    else:
        assert np.all(step.sum(1) == 1)
    assert len(np.unique(path)) == len(path)
    assert path[0] == mdp.grid.state_of(d.start) and path[-1] == mdp.grid.state_of(d.target)


def test_discretise_fills_gaps_and_cuts_loops():
    mdp = GridMDP(Grid(Workspace((0, 0, 0), (10, 10, 10)), (10, 10, 10)), 26)
    # a jump of 4 cells, a return to an earlier cell (loop), and a staircase corner
    pts = np.array(
        [
            [0.5, 0.5, 0.5],
            [4.5, 0.5, 0.5],
            [3.5, 0.5, 0.5],
            [4.5, 0.5, 0.5],
            [4.5, 1.5, 0.5],
            [5.5, 1.5, 0.5],
        ]
    )
    cells = mdp.grid.unravel(discretise(mdp, pts)).tolist()
    # thinning goes left to right: (4,0,0) is dropped since (3,0,0) and (4,1,0) touch
    assert cells == [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [4, 1, 0], [5, 1, 0]]


def test_greedy_rollout_and_batch_agree():
    mdp = GridMDP(Grid(Workspace((0, 0, 0), (5, 5, 5)), (5, 5, 5)))
    target = mdp.grid.ravel([4, 4, 4])
    cells = mdp.grid.unravel(mdp.next_state)  # (S, A, 3)
    q = -np.abs(cells - 4).max(-1).astype(float)  # minus Chebyshev distance after the move
    path, reached = greedy_rollout(mdp.next_state, q, 0, target, 50)
    assert reached and len(path) == 5
    starts = np.arange(mdp.n_states)
    assert greedy_reaches(mdp.next_state, q, starts, target, 10).all()
    assert not greedy_reaches(mdp.next_state, q, starts[:1], target, 3).any()
    # a policy that loops never reaches
    q_loop = np.zeros_like(q)
    path, reached = greedy_rollout(mdp.next_state, q_loop, 0, target, 50)
    assert not reached
