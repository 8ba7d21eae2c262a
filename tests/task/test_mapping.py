"""Task frame <-> PSM base frame, units, and the teleoperation mapping."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cosurg.errors import ConfigError
from cosurg.robot import PSMKinematics
from cosurg.task.mapping import (
    BOX_CENTRE_DEPTH_M,
    DVRK_FORCE_DIMENSION_SCALE,
    MM_PER_M,
    R_BASE_TIP_DOWN,
    TaskFrame,
    TeleopConfig,
    Teleoperation,
    m_to_mm,
    mm_to_m,
)
from cosurg.workspace import Workspace

coord = st.floats(-1e3, 1e3, allow_nan=False)
point = st.tuples(coord, coord, coord)


def _box_points(n: int) -> np.ndarray:
    ws = Workspace()
    g = np.linspace(0.0, 1.0, n)
    u = np.array(list(itertools.product(g, g, g)))
    return ws.lo_mm + u * ws.size_mm


def test_default_frame_puts_box_centre_under_rcm():
    frame = TaskFrame.under_rcm()
    # Hand-computed: the centre (50, 50, 35) mm sits 150 mm straight below the RCM.
    np.testing.assert_allclose(frame.to_base_m([50.0, 50.0, 35.0]), [0.0, 0.0, -0.150], atol=1e-15)
    np.testing.assert_allclose(frame.to_base_m([0.0, 0.0, 0.0]), [-0.05, -0.05, -0.185], atol=1e-15)
    assert BOX_CENTRE_DEPTH_M == 0.150


def test_tool_points_down():
    kin = PSMKinematics()
    np.testing.assert_array_equal(R_BASE_TIP_DOWN[:, 2], [0.0, 0.0, -1.0])
    np.testing.assert_allclose(kin.forward(np.zeros(6))[:3, :3], R_BASE_TIP_DOWN, atol=1e-15)


def test_whole_box_reachable_with_tool_down():
    """Corners and an 11^3 grid: IK reaches every pose within the limits and safe distance."""
    kin = PSMKinematics()
    assert kin.safe_distance_m == 0.045
    lo, hi = kin.command_limits
    frame = TaskFrame.under_rcm()
    ws = Workspace()
    corners = np.array(list(itertools.product(*zip(ws.lo, ws.hi, strict=True))))
    assert len(corners) == 8
    points = np.concatenate([corners, _box_points(11)])
    poses = frame.tip_pose_m(points)
    shaft_end = np.empty(len(points))
    for i, T in enumerate(poses):
        res = kin.solve(T)
        assert not res.clamped, f"{points[i]} mm: {res.reason}"
        assert np.all(res.q >= lo) and np.all(res.q <= hi)
        np.testing.assert_allclose(kin.forward(res.q), T, atol=1e-9)
        shaft_end[i] = res.q[2] - 0.0156  # distance RCM -> end of the shaft [m]
    assert shaft_end.min() >= 0.045


def test_unit_conversion_is_exact_factor():
    assert MM_PER_M == 1000.0
    np.testing.assert_array_equal(mm_to_m([1000.0, -250.0]), [1.0, -0.25])
    np.testing.assert_array_equal(m_to_mm([0.001, 2.0]), [1.0, 2000.0])


def _rotated_frame() -> TaskFrame:
    c, s = np.cos(0.3), np.sin(0.3)
    T = np.eye(4)
    T[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.array(
        [[1.0, 0.0, 0.0], [0.0, np.cos(0.7), -np.sin(0.7)], [0.0, np.sin(0.7), np.cos(0.7)]]
    )
    T[:3, 3] = (0.01, -0.02, -0.2)
    return TaskFrame(T)


@settings(max_examples=100, deadline=None)
@given(point)
def test_round_trip_mm_m(p):
    p = np.array(p)
    for frame in (TaskFrame.under_rcm(), _rotated_frame()):
        b = frame.to_base_m(p)
        np.testing.assert_allclose(frame.to_task_mm(b), p, atol=1e-9)
        # The per-tick forms agree with the array forms.
        pose = frame.tip_pose_m(np.zeros(3))
        frame.pose_into(*p.tolist(), pose)
        np.testing.assert_allclose(pose[:3, 3], b, atol=1e-15)
        np.testing.assert_array_equal(pose[:3, :3], frame.R_base_tip)
        out = np.zeros(3)
        frame.position_into(pose, out)
        np.testing.assert_allclose(out, p, atol=1e-9)


def test_frame_validation():
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ConfigError, match="T_base_task"):
        TaskFrame(bad)
    with pytest.raises(ConfigError, match="R_base_tip"):
        TaskFrame(np.eye(4), -np.eye(3))
    with pytest.raises(ConfigError, match="depth_m"):
        TaskFrame.under_rcm(depth_m=float("nan"))


def test_teleop_scale_and_clutch():
    tele = Teleoperation()
    assert tele.config.motion_scale == 0.2
    tele.reset([100.0, 0.0, 0.0], [50.0, 50.0, 35.0])
    np.testing.assert_allclose(tele.map([110.0, 0.0, -5.0]), [52.0, 50.0, 34.0])
    # Clutch pressed: handle moves 40 mm, the hand holds.
    tele.set_clutch(True)
    np.testing.assert_allclose(tele.map([150.0, 0.0, -5.0]), [52.0, 50.0, 34.0])
    # Released: re-anchored at (150, 0, -5) <-> (52, 50, 34).
    tele.set_clutch(False)
    np.testing.assert_allclose(tele.map([150.0, 0.0, -5.0]), [52.0, 50.0, 34.0])
    np.testing.assert_allclose(tele.map([150.0, 10.0, -5.0]), [52.0, 52.0, 34.0])
    # A dropped (NaN) sample holds the last position.
    np.testing.assert_allclose(tele.map([np.nan, 0.0, 0.0]), [52.0, 52.0, 34.0])


def test_teleop_rotation_and_dvrk_scale():
    R = ((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0))  # master x -> task y
    tele = Teleoperation(TeleopConfig(DVRK_FORCE_DIMENSION_SCALE, R))
    tele.reset([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(tele.map([10.0, 0.0, 0.0]), [0.0, 4.0, 0.0], atol=1e-15)
    with pytest.raises(ConfigError, match="motion_scale"):
        TeleopConfig(motion_scale=0.0)
    with pytest.raises(ConfigError, match="R_task_master"):
        TeleopConfig(R_task_master=((1.0, 0.0, 0.0),) * 3)
