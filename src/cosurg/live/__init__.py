"""Live teleoperation: the real-time loop, the participant's session, the browser page.

* :mod:`~cosurg.live.loop`: :func:`run_live_trial` on absolute deadlines, period statistics,
  the latest-value hand-off to the viewer.
* :mod:`~cosurg.live.config`: :class:`SessionConfig` (the options of ``cosurg live``).
* :mod:`~cosurg.live.session`: :func:`run_session` (``cosurg live``): protocol, recording
  through the study store, e-stop, resume, questionnaire.
* :mod:`~cosurg.live.viewer`: the viser page (scene, panel, questionnaire) on its own thread.
* :mod:`~cosurg.live.viewer_process`: that page in a process of its own (what ``cosurg live``
  runs), so that it never holds the control loop's GIL.
* :mod:`~cosurg.live.replay_view`: ``cosurg view``, recorded trials in the browser.

``live`` sits beside ``study``: it runs trials through ``cosurg.task`` and records through
``cosurg.study.store``. viser is imported only by the viewers (the ``live`` extra).
"""

from __future__ import annotations

from cosurg._exports import lazy

_LAZY = {
    "SessionConfig": "config",
    "SessionResult": "config",
    "run_session": "session",
    "run_live_trial": "loop",
}

__all__ = [*_LAZY]
__getattr__, __dir__ = lazy(__name__, _LAZY, globals())
