"""The task layer: task frame and teleoperation mapping, the trial loop, the Gymnasium env.

* :mod:`~cosurg.task.mapping`: task frame (mm) <-> PSM base frame (m); motion scale, clutch.
* :mod:`~cosurg.task.config`: :class:`TaskConfig`, the settings of a trial.
* :mod:`~cosurg.task.trajectory_follow`: :func:`run_trial`, :class:`TrialSpec`,
  :class:`TrialRecord` (Sec. IV-B).
* :mod:`~cosurg.task.env`: ``TrajectoryFollowEnv``, registered as ``cosurg/TrajectoryFollow-v0``.

Importing this package is light (``import cosurg`` calls :func:`register_envs`):
the names below are imported on first use.
"""

from __future__ import annotations

from cosurg._exports import lazy
from cosurg.task.registration import ENV_ID, register

register_envs = register
"""Register the Gymnasium environment (idempotent); see :mod:`cosurg.task.registration`."""

_LAZY = {
    "TaskFrame": "mapping",
    "Teleoperation": "mapping",
    "TeleopConfig": "mapping",
    "mm_to_m": "mapping",
    "m_to_mm": "mapping",
    "MM_PER_M": "mapping",
    "TaskConfig": "config",
    "TrialSpec": "trajectory_follow",
    "TrialRecord": "trajectory_follow",
    "TrajectoryFollowTask": "trajectory_follow",
    "run_trial": "trajectory_follow",
    "bundled_path": "trajectory_follow",
    "TrajectoryFollowEnv": "env",
}

__all__ = ["ENV_ID", "register_envs", *_LAZY]
__getattr__, __dir__ = lazy(__name__, _LAZY, globals())
