"""The study design: balanced Latin square, seeded trial order, order-independent seeds."""

from __future__ import annotations

from collections import Counter
from dataclasses import replace
from itertools import pairwise, permutations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cosurg.errors import ConfigError
from cosurg.study.protocol import (
    MODES,
    StudyConfig,
    balanced_latin_square,
    design,
    mode_order,
    trial_seed,
)


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6])
def test_balanced_latin_square_properties(n: int) -> None:
    sq = balanced_latin_square(n)
    rows = n if n % 2 == 0 else 2 * n
    assert sq.shape == (rows, n)
    for row in sq:
        assert sorted(row.tolist()) == list(range(n))
    # Each treatment equally often in each position.
    for col in sq.T:
        assert Counter(col.tolist()) == {i: rows // n for i in range(n)}
    # Each ordered pair of distinct treatments equally often adjacent (carry-over).
    adj = Counter((int(a), int(b)) for row in sq for a, b in pairwise(row))
    expected = rows * (n - 1) // (n * (n - 1))
    assert adj == {(a, b): expected for a in range(n) for b in range(n) if a != b}


def test_three_modes_use_all_six_orders_and_first_three_form_a_latin_square() -> None:
    sq = balanced_latin_square(3)
    assert {tuple(r) for r in sq.tolist()} == set(permutations(range(3)))
    for col in sq[:3].T:
        assert sorted(col.tolist()) == [0, 1, 2]
    assert sq[0].tolist() == [0, 1, 2]  # Williams: first row 0, 1, n-1


def test_mode_rows_cycle_over_participants() -> None:
    assert mode_order(0) == MODES
    assert [mode_order(p) for p in range(6)] == [mode_order(p + 6) for p in range(6)]
    assert len({mode_order(p) for p in range(6)}) == 6


def test_default_design_is_the_papers() -> None:
    plans = design(StudyConfig())
    assert len(plans) == 5 * 2 * 3 * 4 == 120
    assert [p.id for p in plans] == list(range(1, 121))
    cells = Counter((p.participant, p.task, p.mode) for p in plans)
    assert set(cells.values()) == {4}
    for p in plans:
        assert p.disturbance == (p.task == 2)
    for pid in ("P1", "P2", "P3", "P4", "P5"):
        mine = [p for p in plans if p.participant == pid]
        assert [p.order for p in mine] == list(range(1, 25))
        assert [p.task for p in mine] == [1] * 12 + [2] * 12  # Task 1 first
        for task in (1, 2):
            blocks = [p.mode for p in mine if p.task == task][::4]
            assert tuple(blocks) == mode_order(int(pid[1:]) - 1)  # same row in both tasks
            for mode in MODES:
                paths = [p.path for p in mine if p.task == task and p.mode == mode]
                assert sorted(paths) == [1, 2, 3, 4]
                # Blocks are contiguous: 4 trials of one mode in a row.
                idx = [i for i, p in enumerate(mine) if p.task == task and p.mode == mode]
                assert idx == list(range(idx[0], idx[0] + 4))


def test_trial_order_is_seeded_and_varies() -> None:
    a = design(StudyConfig(seed=3))
    b = design(StudyConfig(seed=3))
    c = design(StudyConfig(seed=4))
    assert a == b
    assert [p.path for p in a] != [p.path for p in c]
    # Not the same permutation in every block.
    orders = {tuple(p.path for p in a if (p.participant, p.task, p.mode) == k) for k in
              {(p.participant, p.task, p.mode) for p in a}}  # fmt: skip
    assert len(orders) > 5


def test_seeds_depend_only_on_the_trial_identity() -> None:
    full = design(StudyConfig(participants=5, seed=11))
    # Fewer participants, fewer tasks, other paths: the shared trials keep their seeds.
    small = design(StudyConfig(participants=2, seed=11, tasks=(2,), paths=(3, 1)))
    by_key = {(p.participant, p.task, p.mode, p.path): p.seed for p in full}
    for p in small:
        assert p.seed == by_key[(p.participant, p.task, p.mode, p.path)]
    seeds = [p.seed for p in full]
    assert len(set(seeds)) == len(seeds)
    assert all(0 <= s < 2**32 for s in seeds)
    # Independently recomputed: SeedSequence(seed, spawn_key=(0, p, task, mode, path)).
    ss = np.random.SeedSequence(11, spawn_key=(0, 1, 2, MODES.index("auto"), 3))
    assert trial_seed(11, 1, 2, "auto", 3) == int(ss.generate_state(1, np.uint32)[0])


@given(seed=st.integers(0, 2**63 - 1), n=st.integers(1, 8))
def test_design_property(seed: int, n: int) -> None:
    plans = design(StudyConfig(participants=n, seed=seed, paths=(2, 4)))
    assert len(plans) == n * 2 * 3 * 2
    assert len({(p.participant, p.task, p.mode, p.path) for p in plans}) == len(plans)


def test_config_validation_and_dict() -> None:
    with pytest.raises(ConfigError, match="participants"):
        StudyConfig(participants=0)
    with pytest.raises(ConfigError, match="paths"):
        StudyConfig(paths=(1, 5))
    with pytest.raises(ConfigError, match="paths"):
        StudyConfig(paths=(1, 1))
    with pytest.raises(ConfigError, match="tasks"):
        StudyConfig(tasks=(3,))
    with pytest.raises(ConfigError, match="seed"):
        StudyConfig(seed=-1)
    cfg = StudyConfig()
    with pytest.raises(ConfigError, match="estimator"):
        StudyConfig(irl=replace(cfg.irl, estimator="sampled"))
    d = cfg.to_dict()
    assert d["participants"] == 5 and d["seed"] == 0
    assert d["task_config"]["disturbance_t_s"] == 3.0 and d["irl"]["estimator"] == "exact"
