"""The operator input interface: one ``InputDevice`` for simulated and live operators.

An input device gives the operator's hand position once per control period. A
simulated participant (:mod:`cosurg.operators.simulated`) and, later, a live
master (omega.7 / dVRK MTM over ROS) implement the same three calls, so the
task loop never knows which one it drives.

Frames and units: the returned hand position is in the **task frame, in mm,
after motion scaling** (issue #4 §3: simulated operators work in the task frame
directly). A live device applies its own motion scale and clutch before it
returns. Anything specified "at the hand" (e.g. tremor amplitude) therefore
reaches this interface multiplied by the motion scale (default 0.2).

The only feedback an operator gets is the measured tool position passed to
:meth:`InputDevice.read`. It is never told the dominance factor alpha, the
autonomy's command or a disturbance: it sees only where the tool goes.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cosurg.errors import ConformanceError

FloatArray = NDArray[np.float64]


@runtime_checkable
class InputDevice(Protocol):
    """An operator that turns what it sees of the tool into a hand position.

    Call order per trial: ``reset`` once, then ``read`` once per control period
    with the current measured tool position, then (at the end of the session)
    ``close``.
    """

    def reset(
        self,
        reference_mm: ArrayLike,
        start_mm: ArrayLike,
        target_mm: ArrayLike,
        period_s: float,
        seed: int | None = None,
    ) -> FloatArray:
        """Start a trial.

        Args:
            reference_mm: (M, 3) reference path shown to the operator, task frame [mm].
            start_mm: (3,) tool position at the start of the trial [mm].
            target_mm: (3,) target position [mm].
            period_s: control period [s]; ``read`` is called once per period.
            seed: seed of the device's random generator (ignored by live devices).

        Returns:
            (3,) initial hand position in the task frame [mm].
        """
        ...

    def read(self, t_s: float, tool_mm: ArrayLike) -> FloatArray:
        """Hand position for this control period.

        Args:
            t_s: time since the start of the trial [s].
            tool_mm: (3,) current measured tool-tip position, task frame [mm].

        Returns:
            (3,) hand position in the task frame [mm], a new array each call.
        """
        ...

    def close(self) -> None:
        """Release the device (a no-op for simulated operators)."""
        ...


def check_input_device(dev: object, *, n_ticks: int = 300, period_s: float = 0.01) -> None:
    """Conformance check for an :class:`InputDevice` (in the spirit of Gymnasium's check_env).

    Drives ``dev`` in direct teleoperation (the tool follows the hand one period
    later) along a straight 30 mm reference and checks shapes, dtypes,
    finiteness, that each ``read`` returns a fresh array, and that a NaN tool
    reading still gives a finite hand position.

    Raises:
        ConformanceError: naming the call and what was wrong.
    """
    for name in ("reset", "read", "close"):
        if not callable(getattr(dev, name, None)):
            raise ConformanceError(f"input device {type(dev).__name__}: missing method {name}()")
    assert isinstance(dev, InputDevice)
    start = np.array([10.0, 20.0, 30.0])
    target = start + np.array([30.0, 0.0, 0.0])
    reference = start + np.linspace(0.0, 1.0, 31)[:, None] * (target - start)

    def _check(h: object, what: str) -> FloatArray:
        if not isinstance(h, np.ndarray) or h.shape != (3,) or h.dtype != np.float64:
            raise ConformanceError(
                f"input device {type(dev).__name__}: {what} must return a float64 array "
                f"of shape (3,), got {type(h).__name__} {getattr(h, 'shape', '')}"
            )
        if not np.all(np.isfinite(h)):
            raise ConformanceError(f"input device {type(dev).__name__}: {what} returned {h}")
        return h

    h = _check(dev.reset(reference, start, target, period_s, 0), "reset()")
    tool = start.copy()
    prev: FloatArray | None = None
    for k in range(n_ticks):
        h = _check(dev.read(k * period_s, tool), f"read() at tick {k}")
        if prev is not None and h is prev:
            raise ConformanceError(
                f"input device {type(dev).__name__}: read() returned the same array object "
                "twice; it must return a new array each call"
            )
        prev = h
        tool = h.copy()
    _check(dev.read(n_ticks * period_s, np.full(3, np.nan)), "read() with a NaN tool position")
    dev.close()
