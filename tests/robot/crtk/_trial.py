"""One whole trial of bundled path 1 with a simulated participant; prints its path error.

``python _trial.py BACKEND``: BACKEND is a robot name (``kinematic``, ``crtk-ros1``).
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np

from cosurg.operators.simulated import SimulatedParticipant, sample_participants
from cosurg.robot import make_robot
from cosurg.study.metrics import integrated_path_error
from cosurg.task import trajectory_follow as tf

SEED = 7


def trial_error(backend: str) -> dict:
    bundled = getattr(tf, "bundled_path", None) or tf.bundled_trial
    reference, planned = bundled(1)
    spec = tf.TrialSpec(reference, planned, "auto", True, SEED)
    device = SimulatedParticipant(sample_participants(1, seed=0)[0])
    robot = make_robot(backend)
    rec = tf.run_trial(spec, device, tf.TaskConfig(backend=backend, time_limit_s=20.0), robot)
    stats = {k: getattr(robot, k) for k in ("holds", "rejected") if hasattr(robot, k)}
    robot.close()
    if os.environ.get("COSURG_TRIAL_DUMP"):
        np.savez(
            os.environ["COSURG_TRIAL_DUMP"] + backend,
            measured=rec.measured,
            commanded=rec.commanded,
            hand=rec.hand,
            q=rec.q,
        )
    err = integrated_path_error(rec.measured, rec.t + rec.period_s, reference)
    return {"time_mm_s": err.time_mm_s, "n": len(rec.t), "success": rec.success, **stats}


if __name__ == "__main__":
    print(json.dumps(trial_error(sys.argv[1])))
