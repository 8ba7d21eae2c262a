"""``cosurg view``: the replay page of a recorded trial (served on the loopback only)."""

from __future__ import annotations

import numpy as np
import pytest

from cosurg.errors import StoreError
from cosurg.live.replay_view import ReplayViewer, alpha_colours, rule_colours
from cosurg.live.session import SessionConfig, run_session
from cosurg.live.viewer import RULE_COLOURS

from .test_browser import _listeners


def test_colour_maps():
    np.testing.assert_array_equal(alpha_colours(np.array([0.0, 1.0, np.nan, 2.0])),
                                  [[34, 139, 230], [250, 82, 82], [34, 139, 230],
                                   [250, 82, 82]])  # fmt: skip
    np.testing.assert_array_equal(rule_colours(np.array([-1, 0, 1, 2])),
                                  [RULE_COLOURS[i] for i in (-1, 0, 1, 2)])  # fmt: skip


def test_view_serves_a_recorded_trial_on_loopback(out_dir):
    res = run_session(
        SessionConfig("P05", out_dir, device="simulated", protocol="single", mode="simple",
                      autostart=True, questionnaire=False, viewer=False),
        log=lambda _s: None,
    )  # fmt: skip
    with pytest.raises(StoreError, match="--trial 99"):
        ReplayViewer(res.db_path, trial=99, port=0)
    v = ReplayViewer(res.db_path, port=0)
    try:
        assert _listeners("tcp", v.port) == {"127.0.0.1"}
        n = len(v._rec["measured"])
        assert n > 10 and v._slider.max == n - 1
        assert "P05" in v._md_outcome.content and "simple" in v._md_outcome.content
    finally:
        v.close()
