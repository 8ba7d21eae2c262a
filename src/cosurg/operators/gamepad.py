"""A gamepad as a rate-control hand controller (``--device gamepad``; pygame's joystick).

Needs the optional extra ``cosurg[devices]`` (pygame). pygame runs headless here
(``SDL_VIDEODRIVER=dummy``, ``SDL_AUDIODRIVER=dummy``, set if unset): no window opens.
The sticks set a velocity (see :mod:`cosurg.operators.rate_control`: dead band 0.1, top
speed 100 mm/s at the handle = 20 mm/s of hand at the motion scale 0.2), integrated to a
handle position.

Default mapping (:class:`GamepadMapping`, an Xbox-layout pad as SDL 2 numbers it on Linux;
other pads: pass your own mapping, ``python -m pygame.examples.joystick`` shows the numbers):

=================  ====================================================================
control            effect
=================  ====================================================================
left stick x       handle +x (right)
left stick y       handle +y (push up = +y; SDL's y axis points down, so it is negated)
right stick y      handle +z (push up = +z)
RB (button 5)      dead-man clutch: *hold* to drive the tool; release = clutch open, the
                   tool holds; after a dropout, release and press again to resume
A (button 0)       start / next trial
Back (button 6)    e-stop (aborts the trial)
=================  ====================================================================
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from cosurg.errors import DeviceError
from cosurg.operators.rate_control import (
    DEFAULT_DEAD_BAND,
    DEFAULT_MAX_SPEED_MM_S,
    RateControlSource,
)


@dataclass(frozen=True)
class GamepadMapping:
    """Which joystick axes and buttons do what.

    Attributes:
        axes: joystick axis index for handle x, y, z.
        signs: sign applied to each axis (SDL's stick y axes point down).
        engage_button: held = clutch engaged (dead-man).
        start_button: start / next.
        estop_button: e-stop.
    """

    axes: tuple[int, int, int] = (0, 1, 4)
    signs: tuple[float, float, float] = (1.0, -1.0, -1.0)
    engage_button: int = 5
    start_button: int = 0
    estop_button: int = 6


class PygameGamepadReader:
    """Reads one joystick through pygame (must be made and used in one thread).

    Raises:
        DeviceError: pygame is not installed, or no gamepad is connected.
    """

    def __init__(self, index: int = 0, mapping: GamepadMapping | None = None) -> None:
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        try:
            import pygame
        except ImportError:
            raise DeviceError(
                "gamepad: pygame is not installed; pip install 'cosurg[devices]'"
            ) from None
        self._pg: Any = pygame
        self.mapping = mapping if mapping is not None else GamepadMapping()
        pygame.display.init()  # the event pump needs the (dummy) video subsystem
        pygame.joystick.init()
        n = pygame.joystick.get_count()
        if n == 0:
            self.close()
            raise DeviceError(
                "gamepad: no gamepad found (pygame sees 0 joysticks); "
                "connect one or choose another --device"
            )
        if not 0 <= index < n:
            self.close()
            raise DeviceError(f"gamepad: no gamepad number {index}; pygame sees {n} (0..{n - 1})")
        js = pygame.joystick.Joystick(index)
        js.init()
        m = self.mapping
        need_axes, need_buttons = (
            max(m.axes) + 1,
            1 + max(m.engage_button, m.start_button, m.estop_button),
        )
        if js.get_numaxes() < need_axes or js.get_numbuttons() < need_buttons:
            name = js.get_name()
            self.close()
            raise DeviceError(
                f"gamepad: {name!r} has {js.get_numaxes()} axes and "
                f"{js.get_numbuttons()} buttons; the mapping needs "
                f"{need_axes} and {need_buttons}"
            )
        self._js = js
        self.device_name = js.get_name()

    def poll(self) -> tuple[tuple[float, float, float], bool, bool, bool]:
        self._pg.event.pump()
        js, m = self._js, self.mapping
        d = tuple(s * float(js.get_axis(a)) for a, s in zip(m.axes, m.signs, strict=True))
        return (
            (d[0], d[1], d[2]),
            bool(js.get_button(m.engage_button)),
            bool(js.get_button(m.start_button)),
            bool(js.get_button(m.estop_button)),
        )

    def close(self) -> None:
        self._pg.joystick.quit()
        self._pg.display.quit()


class GamepadSource(RateControlSource):
    """A gamepad (see the module docstring for the mapping); ``has_clutch`` = True (RB).

    Args:
        index: joystick number (0: the first).
        mapping: axes and buttons.
        max_speed_mm_s: handle speed at full deflection [mm/s].
        dead_band: stick dead band in [0, 1).
        poll_hz: polling rate [Hz].
        reader_factory: makes the reader (tests pass a fake; default pygame).
    """

    def __init__(
        self,
        index: int = 0,
        *,
        mapping: GamepadMapping | None = None,
        max_speed_mm_s: float = DEFAULT_MAX_SPEED_MM_S,
        dead_band: float = DEFAULT_DEAD_BAND,
        poll_hz: float = 250.0,
        reader_factory: Any = None,
        name: str = "gamepad",
    ) -> None:
        factory = reader_factory or (lambda: PygameGamepadReader(index, mapping))
        super().__init__(
            factory,
            has_clutch=True,
            poll_hz=poll_hz,
            max_speed_mm_s=max_speed_mm_s,
            dead_band=dead_band,
            name=name,
        )
