import numpy as np
import pytest

from cosurg.errors import ConfigError
from cosurg.workspace import Grid, Workspace


def test_grid_maps_positions_and_centres_vectorised():
    g = Grid()
    assert g.n_states == 22**3
    np.testing.assert_allclose(g.cell_mm, [100 / 22, 100 / 22, 70 / 22])
    rng = np.random.default_rng(0)
    p = rng.uniform([0, 0, 0], [100, 100, 70], size=(1000, 3))
    s = g.state_of(p)
    c = g.centre_of(s)
    assert s.shape == (1000,) and c.shape == (1000, 3)
    assert np.all(np.abs(c - p) <= g.cell_mm / 2 + 1e-9)
    np.testing.assert_array_equal(g.state_of(c), s)
    np.testing.assert_array_equal(g.ravel(g.unravel(s)), s)


def test_grid_hand_values():
    g = Grid(Workspace((0, 0, 0), (10, 10, 10)), (2, 5, 10))
    np.testing.assert_array_equal(
        g.cell_of([[0, 0, 0], [9.99, 9.99, 9.99], [5, 2, 1]]), [[0, 0, 0], [1, 4, 9], [1, 1, 1]]
    )
    assert g.state_of([5, 2, 1]) == 1 * 50 + 1 * 10 + 1
    np.testing.assert_allclose(g.centre_of(0), [2.5, 1, 0.5])
    # the upper faces belong to the last cell
    np.testing.assert_array_equal(g.cell_of([10, 10, 10]), [1, 4, 9])


def test_workspace_validation_and_clip():
    with pytest.raises(ConfigError):
        Workspace((0, 0, 0), (0, 1, 1))
    with pytest.raises(ConfigError):
        Grid(shape=(0, 2, 2))
    ws = Workspace()
    np.testing.assert_allclose(ws.clip([np.nan, -5, 80]), [50, 0, 70])
    assert ws.contains([[50, 50, 35], [101, 0, 0]]).tolist() == [True, False]
