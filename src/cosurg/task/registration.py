"""Registration of the Gymnasium environment by name (no environment code imported).

``register()`` imports only ``gymnasium`` itself (about 60 ms on top of NumPy);
the environment module, the controller and any robot backend are imported by
``gymnasium.make`` when the environment is first made.
"""

from __future__ import annotations

ENV_ID = "cosurg/TrajectoryFollow-v0"
"""Gymnasium id of :class:`cosurg.task.env.TrajectoryFollowEnv`."""
ARBITRATION_ENV_ID = "cosurg/Arbitration-v0"
"""Gymnasium id of :class:`cosurg.task.arbitration_env.ArbitrationEnv`."""


def register() -> None:
    """Register ``cosurg/TrajectoryFollow-v0`` and ``cosurg/Arbitration-v0``; idempotent."""
    import gymnasium

    # The environments end their episodes themselves (success or time limit), so no
    # TimeLimit wrapper (max_episode_steps) is added.
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="cosurg.task.env:TrajectoryFollowEnv")
    if ARBITRATION_ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=ARBITRATION_ENV_ID, entry_point="cosurg.task.arbitration_env:ArbitrationEnv"
        )
