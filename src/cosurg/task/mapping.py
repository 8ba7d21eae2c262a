"""Task frame (mm) <-> PSM base frame (m), and the teleoperation mapping (scale, clutch).

This module is the one place where millimetres become metres (issue #4 §3).

**The task frame.** The workspace box of :mod:`cosurg.workspace` (default
x, y in [0, 100], z in [0, 70] mm, z up) is placed under the PSM's remote centre
of motion (the base frame origin, base z up, the shaft pointing along -z at q = 0)
by a fixed rigid transform ``T_base_task``: no rotation, and a translation that
puts the centre of the box ``BOX_CENTRE_DEPTH_M`` = 150 mm straight below the RCM.
So ``p_base_m = R_base_task @ (p_task_mm / 1000) + t_base_task_m``. With the tool
pointing straight down (:data:`R_BASE_TIP_DOWN`, the tip orientation at q = 0),
every point of the default box is reachable within the joint limits and the
45 mm safe distance; 150 mm balances the insertion's margins at the top and the
bottom of the box (closest joint limit over the box: 45 mm of insertion, 0.44 rad
of outer pitch, 0.91 rad of wrist pitch; see ``tests/task/test_mapping.py``).

**Teleoperation.** A live master (omega.7, dVRK MTM) reports its handle in its
own frame; :class:`Teleoperation` maps it into the task frame through a rotation,
a motion scale (default 0.2; the dVRK's ForceDimension teleoperation uses 0.4)
and a clutch: while the clutch is open the mapped hand position holds still, and
on re-engaging the offset between handle and hand is re-anchored, so the tool
does not jump. Simulated operators (:mod:`cosurg.operators`) work in the task
frame directly: their output is the hand position *after* this mapping (scale
already applied), so the task loop never calls :class:`Teleoperation` for them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosurg.errors import ConfigError
from cosurg.workspace import Workspace

FloatArray = NDArray[np.float64]

MM_PER_M = 1000.0
"""Millimetres per metre: the only unit conversion of the library."""

BOX_CENTRE_DEPTH_M = 0.150
"""Depth of the workspace box's centre below the RCM [m]."""

#: Tip orientation with the tool pointing straight down (base -z): FK at q = 0.
R_BASE_TIP_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
R_BASE_TIP_DOWN.flags.writeable = False

DVRK_FORCE_DIMENSION_SCALE = 0.4
"""Motion scale of the dVRK's ForceDimension (omega.7) teleoperation."""


def mm_to_m(p_mm: ArrayLike) -> FloatArray:
    """Millimetres -> metres, any shape."""
    return np.asarray(p_mm, dtype=np.float64) / MM_PER_M


def m_to_mm(p_m: ArrayLike) -> FloatArray:
    """Metres -> millimetres, any shape."""
    return np.asarray(p_m, dtype=np.float64) * MM_PER_M


@dataclass(frozen=True, eq=False)
class TaskFrame:
    """The fixed transform from the task frame (mm) to the PSM base frame (m).

    Attributes:
        T_base_task: (4, 4) rigid transform with its translation in metres, applied
            to task positions converted to metres: ``p_base = T_base_task @ [p_task / 1000; 1]``.
        R_base_tip: (3, 3) tool orientation held for every command (tool pointing down).
    """

    T_base_task: FloatArray
    R_base_tip: FloatArray = field(default_factory=lambda: R_BASE_TIP_DOWN.copy())

    _R: tuple[tuple[float, ...], ...] = field(init=False, repr=False)
    _t: tuple[float, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        T = np.array(self.T_base_task, dtype=np.float64)
        R_tip = np.array(self.R_base_tip, dtype=np.float64)
        if (
            T.shape != (4, 4)
            or not np.all(np.isfinite(T))
            or not _is_rotation(T[:3, :3])
            or not np.array_equal(T[3], [0.0, 0.0, 0.0, 1.0])
        ):
            raise ConfigError(
                f"task frame T_base_task: expected a finite rigid (4, 4) transform, "
                f"got {self.T_base_task}"
            )
        if R_tip.shape != (3, 3) or not _is_rotation(R_tip):
            raise ConfigError(
                f"task frame R_base_tip: expected a proper (3, 3) rotation, got {self.R_base_tip}"
            )
        for a in (T, R_tip):
            a.flags.writeable = False
        object.__setattr__(self, "T_base_task", T)
        object.__setattr__(self, "R_base_tip", R_tip)
        # Plain floats for the per-tick conversions (faster than NumPy on 3 elements).
        object.__setattr__(self, "_R", tuple(tuple(r) for r in T[:3, :3].tolist()))
        object.__setattr__(self, "_t", tuple(T[:3, 3].tolist()))

    @classmethod
    def under_rcm(
        cls, workspace: Workspace | None = None, depth_m: float = BOX_CENTRE_DEPTH_M
    ) -> TaskFrame:
        """The box's axes parallel to the base's, its centre ``depth_m`` below the RCM."""
        ws = workspace if workspace is not None else Workspace()
        if not (math.isfinite(depth_m) and depth_m > 0.0):
            raise ConfigError(f"task frame depth_m: expected a finite depth > 0 m, got {depth_m}")
        T = np.eye(4)
        T[:3, 3] = -mm_to_m(0.5 * (ws.lo_mm + ws.hi_mm)) + np.array([0.0, 0.0, -depth_m])
        return cls(T)

    # -- arrays -------------------------------------------------------------------

    def to_base_m(self, p_task_mm: ArrayLike) -> FloatArray:
        """Task positions (..., 3) [mm] -> base positions (..., 3) [m]."""
        p = mm_to_m(p_task_mm)
        return p @ self.T_base_task[:3, :3].T + self.T_base_task[:3, 3]

    def to_task_mm(self, p_base_m: ArrayLike) -> FloatArray:
        """Base positions (..., 3) [m] -> task positions (..., 3) [mm]."""
        p = np.asarray(p_base_m, dtype=np.float64) - self.T_base_task[:3, 3]
        return m_to_mm(p @ self.T_base_task[:3, :3])

    def tip_pose_m(self, p_task_mm: ArrayLike) -> FloatArray:
        """Tool-tip pose(s) T_base_tip (..., 4, 4) [m] for task positions (..., 3) [mm]."""
        p = self.to_base_m(p_task_mm)
        T = np.zeros((*p.shape[:-1], 4, 4))
        T[..., :3, :3] = self.R_base_tip
        T[..., :3, 3] = p
        T[..., 3, 3] = 1.0
        return T

    # -- control tick (no arrays allocated) ------------------------------------------

    def pose_into(self, x_mm: float, y_mm: float, z_mm: float, out: FloatArray) -> None:
        """Write the translation of T_base_tip for one task position into ``out`` (4, 4).

        ``out`` must already hold the orientation (start from :meth:`tip_pose_m`).
        """
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._R
        tx, ty, tz = self._t
        x, y, z = x_mm / MM_PER_M, y_mm / MM_PER_M, z_mm / MM_PER_M
        out[0, 3] = r00 * x + r01 * y + r02 * z + tx
        out[1, 3] = r10 * x + r11 * y + r12 * z + ty
        out[2, 3] = r20 * x + r21 * y + r22 * z + tz

    def position_into(self, T_base_tip: FloatArray, out: FloatArray) -> None:
        """Write the task position [mm] of a tip pose (4, 4) [m] into ``out`` (3,)."""
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._R
        tx, ty, tz = self._t
        x = float(T_base_tip[0, 3]) - tx
        y = float(T_base_tip[1, 3]) - ty
        z = float(T_base_tip[2, 3]) - tz
        out[0] = (r00 * x + r10 * y + r20 * z) * MM_PER_M
        out[1] = (r01 * x + r11 * y + r21 * z) * MM_PER_M
        out[2] = (r02 * x + r12 * y + r22 * z) * MM_PER_M


@dataclass(frozen=True)
class TeleopConfig:
    """Master-to-task mapping.

    Attributes:
        motion_scale: hand displacement in the task frame per unit of handle
            displacement (0.2 by default; the dVRK ForceDimension teleop uses 0.4).
        R_task_master: (3, 3) rotation from the master's frame to the task frame,
            row-major as nested tuples (identity by default).
    """

    motion_scale: float = 0.2
    R_task_master: tuple[tuple[float, float, float], ...] = (
        (1.0, 0.0, 0.0),
        (0.0, 1.0, 0.0),
        (0.0, 0.0, 1.0),
    )

    def __post_init__(self) -> None:
        if not (math.isfinite(self.motion_scale) and self.motion_scale > 0.0):
            raise ConfigError(
                f"teleop motion_scale: expected a finite value > 0, got {self.motion_scale}"
            )
        R = np.asarray(self.R_task_master, dtype=np.float64)
        if R.shape != (3, 3) or not _is_rotation(R):
            raise ConfigError(
                f"teleop R_task_master: expected a proper rotation, got {self.R_task_master}"
            )


class Teleoperation:
    """Scaled, clutched mapping of a master handle [mm, master frame] to the hand [mm, task].

    While engaged: ``hand = anchor_hand + scale * R_task_master @ (handle - anchor_handle)``.
    While the clutch is open, :meth:`map` keeps returning the last hand position;
    engaging again re-anchors at the current handle and hand, so no motion made
    while clutched reaches the tool.

    Args:
        config: scale and rotation; the defaults if omitted.
    """

    def __init__(self, config: TeleopConfig | None = None) -> None:
        self.config = config if config is not None else TeleopConfig()
        self._R = np.asarray(self.config.R_task_master, dtype=np.float64)
        self._scale = float(self.config.motion_scale)
        self._anchor_handle = np.zeros(3)
        self._anchor_hand = np.zeros(3)
        self._hand = np.zeros(3)
        self._handle = np.zeros(3)
        self.engaged = True

    def reset(self, handle_mm: ArrayLike, hand_mm: ArrayLike) -> None:
        """Anchor the handle position [mm, master] to the hand position [mm, task]; engage."""
        handle = _finite3(handle_mm, "handle_mm")
        hand = _finite3(hand_mm, "hand_mm")
        self._anchor_handle[:] = self._handle[:] = handle
        self._anchor_hand[:] = self._hand[:] = hand
        self.engaged = True

    def set_clutch(self, pressed: bool) -> None:
        """Press (True: open, the tool holds) or release (False: re-anchor and engage)."""
        if pressed:
            self.engaged = False
        elif not self.engaged:
            self._anchor_handle[:] = self._handle
            self._anchor_hand[:] = self._hand
            self.engaged = True

    def map(self, handle_mm: ArrayLike) -> FloatArray:
        """Hand position (3,) [mm, task frame] for a handle position (3,) [mm, master].

        A non-finite handle reading is treated as a dropped sample (last value kept).
        """
        h = np.asarray(handle_mm, dtype=np.float64)
        if h.shape != (3,):
            raise ConfigError(f"teleop handle_mm: expected shape (3,), got {h.shape}")
        if np.all(np.isfinite(h)):
            self._handle[:] = h
        if self.engaged:
            self._hand[:] = self._anchor_hand + self._scale * (
                self._R @ (self._handle - self._anchor_handle)
            )
        return self._hand.copy()


def _is_rotation(R: FloatArray) -> bool:
    return bool(
        np.all(np.isfinite(R))
        and np.abs(R.T @ R - np.eye(3)).max() < 1e-9
        and np.linalg.det(R) > 0.0
    )


def _finite3(p: ArrayLike, name: str) -> FloatArray:
    a = np.asarray(p, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ConfigError(f"teleop {name}: expected a finite (3,) position [mm], got {p!r}")
    return a
