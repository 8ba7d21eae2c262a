"""The readings a sweep can select: the direction error's path vector, auto's starting alpha."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosurg.control.arbitration import ArbitrationConfig, make_arbitration
from cosurg.control.shared import SharedControlConfig, SharedController
from cosurg.errors import ConfigError
from cosurg.planning.potential_field import PotentialField
from cosurg.workspace import Workspace


def _run(direction: str) -> SharedController:
    """An operator 2 mm beside a straight path along x, moving parallel to it (alpha 0)."""
    c = (np.asarray(Workspace().lo) + np.asarray(Workspace().hi)) / 2
    path = c + np.linspace(-20, 20, 81)[:, None] * np.array([1.0, 0.0, 0.0])
    cfg = SharedControlConfig(arbitration=ArbitrationConfig(mode="none"), direction_error=direction)
    ctrl = SharedController(PotentialField(path), cfg)
    hand = c + np.array([-10.0, 2.0, 0.0])
    ctrl.reset(hand, hand)
    for k in range(80):
        ctrl.step(hand + np.array([0.15 * (k + 1), 0.0, 0.0]), 0.01 * k)
    return ctrl


def test_direction_error_readings_against_hand_computed_vectors() -> None:
    m_step = 10 * 0.25  # horizon x autonomy step [mm]
    look = _run("lookahead")
    # from the tool to the path point m steps ahead: (m step, -2, 0), e = atan(2 / 2.5)
    np.testing.assert_allclose(look.planned_vector, [m_step, -2.0, 0.0], atol=1e-9)
    assert look.e_deg == pytest.approx(math.degrees(math.atan2(2.0, m_step)), abs=1.0)
    tangent = _run("tangent")
    w = np.asarray(tangent.planned_vector)
    np.testing.assert_allclose(w / np.linalg.norm(w), [1.0, 0.0, 0.0], atol=1e-12)
    assert tangent.e_deg < 1.0  # parallel drift shows no direction error
    advance = _run("advance")
    np.testing.assert_allclose(advance.planned_vector, [m_step, 0.0, 0.0], atol=1e-9)
    assert advance.e_deg < 1.0
    with pytest.raises(ConfigError, match="direction_error: expected one of"):
        SharedControlConfig(direction_error="normal")


def test_auto_start_alpha_is_its_own_field() -> None:
    cfg = ArbitrationConfig(alpha=0.3, alpha_start=0.0)
    assert make_arbitration(cfg).initial_alpha() == 0.0
    simple = make_arbitration(ArbitrationConfig(mode="simple", alpha=0.3, alpha_start=0.0))
    assert simple.initial_alpha() == 0.3
    assert make_arbitration(ArbitrationConfig(alpha=0.3)).initial_alpha() == 0.3  # default
    with pytest.raises(ConfigError, match="alpha_start"):
        ArbitrationConfig(alpha_start=1.5)
