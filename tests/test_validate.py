"""The one validator of positions: the same bad input gives the same DataError everywhere."""

from __future__ import annotations

import numpy as np
import pytest

from cosurg.errors import DataError
from cosurg.planning import Polyline, PotentialField, smooth_path
from cosurg.task import TrialSpec
from cosurg.validate import as_point_mm, as_points_mm


def test_points_are_copied_read_only_float64() -> None:
    src = [[0, 0, 0], [1, 2, 3]]
    a = as_points_mm(src, "p")
    assert a.dtype == np.float64 and a.shape == (2, 3) and not a.flags.writeable
    np.testing.assert_array_equal(a, src)


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        ([[0.0, 0.0]], r"\(N, 3\)"),
        ([[0.0, 0.0, 0.0]], "N >= 2"),
        ([[0.0, 0.0, 0.0], [1.0, np.nan, 0.0]], "row 1 is not finite"),
        ([[0.0, 0.0, 0.0], [np.inf, 0.0, 0.0]], "row 1 is not finite"),
        ("abc", r"\(N, 3\)"),
    ],
)
def test_bad_points_name_the_input(bad: object, match: str) -> None:
    with pytest.raises(DataError, match=match) as e:
        as_points_mm(bad, "my path")  # type: ignore[arg-type]
    assert str(e.value).startswith("my path: ")


def test_distinct_points_required_when_asked() -> None:
    same = [[1.0, 1.0, 1.0]] * 3
    assert as_points_mm(same, "p").shape == (3, 3)
    with pytest.raises(DataError, match="two distinct points"):
        as_points_mm(same, "p", distinct=True)


@pytest.mark.parametrize("bad", [[1.0, 2.0], [0.0, np.nan, 1.0], "xyz", [[1.0, 2.0, 3.0]]])
def test_bad_point(bad: object) -> None:
    with pytest.raises(DataError, match="my point: expected a finite"):
        as_point_mm(bad, "my point")  # type: ignore[arg-type]


def test_every_entry_point_raises_data_error_for_the_same_bad_path() -> None:
    bad = np.array([[0.0, 0.0, 0.0], [1.0, np.nan, 0.0], [2.0, 0.0, 0.0]])
    good = np.array([[10.0, 10.0, 10.0], [20.0, 10.0, 10.0]])
    calls = [
        lambda: Polyline(bad),
        lambda: PotentialField(bad),
        lambda: smooth_path(bad),
        lambda: TrialSpec(bad, good, "none", False, 0),
        lambda: TrialSpec(good, bad, "none", False, 0),
    ]
    for call in calls:
        with pytest.raises(DataError, match="row 1 is not finite"):
            call()
