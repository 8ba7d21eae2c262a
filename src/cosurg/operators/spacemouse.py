"""A 3Dconnexion SpaceMouse as a rate-control hand controller (``--device spacemouse``).

Needs the optional extra ``cosurg[devices]`` (pyspacemouse) and the system's HID API
library (Debian: ``libhidapi-hidraw0``), plus read access to the device's ``/dev/hidraw*``.
Pushing the cap sets a velocity (see :mod:`cosurg.operators.rate_control`: dead band 0.1,
top speed 100 mm/s at the handle = 20 mm/s of hand at the motion scale 0.2), integrated
to a handle position; the rotations are not used.

Mapping (:class:`SpaceMouseMapping`): the cap's x, y, z translation -> handle x, y, z
(pyspacemouse's right-handed z-up convention where available); left button (0) = start /
next; right button (1) = e-stop. A SpaceMouse has no clutch button to spare
(``has_clutch`` = False): the cap at rest holds the hand still, and after a dropout
:class:`~cosurg.operators.live.LiveInput` re-anchors on the first fresh sample.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from cosurg.errors import DeviceError
from cosurg.operators.rate_control import (
    DEFAULT_DEAD_BAND,
    DEFAULT_MAX_SPEED_MM_S,
    RateControlSource,
)


@dataclass(frozen=True)
class SpaceMouseMapping:
    """Signs of the cap's axes and which buttons do what.

    Attributes:
        signs: sign applied to the cap's x, y, z.
        start_button: start / next.
        estop_button: e-stop.
    """

    signs: tuple[float, float, float] = (1.0, 1.0, 1.0)
    start_button: int = 0
    estop_button: int = 1


class PyspacemouseReader:
    """Reads the first SpaceMouse through pyspacemouse.

    Raises:
        DeviceError: pyspacemouse or the HID API is missing, or no SpaceMouse is connected.
    """

    def __init__(self, mapping: SpaceMouseMapping | None = None) -> None:
        try:
            import pyspacemouse
        except ImportError:
            raise DeviceError(
                "spacemouse: pyspacemouse is not installed; pip install 'cosurg[devices]'"
            ) from None
        self.mapping = mapping if mapping is not None else SpaceMouseMapping()
        kw: dict[str, Any] = {}
        conv = getattr(pyspacemouse, "AxisConvention", None)
        if conv is not None and hasattr(conv, "HID_Z_UP"):
            kw["axis_convention"] = conv.HID_Z_UP
        try:
            self._dev: Any = pyspacemouse.open(**kw)
        except (RuntimeError, ValueError, OSError) as exc:
            raise DeviceError(
                f"spacemouse: no SpaceMouse found ({exc}); connect one, "
                "install the HID API library (libhidapi-hidraw0) or choose "
                "another --device"
            ) from None
        if self._dev is None:
            raise DeviceError(
                "spacemouse: no SpaceMouse found; connect one or choose another --device"
            )

    def poll(self) -> tuple[tuple[float, float, float], bool, bool, bool]:
        dev = self._dev
        state = dev.read()
        for _ in range(16):  # drain the HID reports queued since the last poll
            t = state.t
            state = dev.read()
            if state.t == t:
                break
        m = self.mapping
        b = list(state.buttons)

        def pressed(i: int) -> bool:
            return i < len(b) and bool(b[i])

        return (
            (m.signs[0] * float(state.x), m.signs[1] * float(state.y), m.signs[2] * float(state.z)),
            True,
            pressed(m.start_button),
            pressed(m.estop_button),
        )

    def close(self) -> None:
        self._dev.close()


class SpaceMouseSource(RateControlSource):
    """A SpaceMouse (see the module docstring); ``has_clutch`` = False.

    Args:
        mapping: axis signs and buttons.
        max_speed_mm_s: handle speed at full deflection [mm/s].
        dead_band: dead band in [0, 1).
        poll_hz: polling rate [Hz].
        reader_factory: makes the reader (tests pass a fake; default pyspacemouse).
    """

    def __init__(
        self,
        *,
        mapping: SpaceMouseMapping | None = None,
        max_speed_mm_s: float = DEFAULT_MAX_SPEED_MM_S,
        dead_band: float = DEFAULT_DEAD_BAND,
        poll_hz: float = 250.0,
        reader_factory: Any = None,
        name: str = "spacemouse",
    ) -> None:
        factory = reader_factory or (lambda: PyspacemouseReader(mapping))
        super().__init__(
            factory,
            has_clutch=False,
            poll_hz=poll_hz,
            max_speed_mm_s=max_speed_mm_s,
            dead_band=dead_band,
            name=name,
        )
