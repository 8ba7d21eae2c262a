"""The options and the result of a live session (``cosurg live``), and participant ids."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cosurg.errors import ConfigError

__all__ = ["DB_NAME", "DEVICES", "SessionConfig", "SessionResult", "participant_index"]

DB_NAME = "study.db"
DEVICES = ("udp", "spacemouse", "gamepad", "browser", "simulated", "replay:FILE")


@dataclass(frozen=True)
class SessionConfig:
    """The options of ``cosurg live`` (one to one).

    Attributes:
        participant: participant id; it must end in the participant's number (P01).
        out_dir: output folder (``study.db``, ``cache/``).
        device: ``udp``, ``spacemouse``, ``gamepad``, ``browser``, ``simulated`` or
            ``replay:FILE``.
        protocol: ``full`` (familiarisation, 24 trials, questionnaire) or ``single``.
        task, mode, path: the trial of ``--protocol single`` (path = ``--trial``).
        robot: robot backend name (any registered one).
        port: viewer port (the next free one is taken if it is busy).
        udp_port: port of the ``udp`` device.
        rate_hz: control rate [Hz].
        autostart: start each trial as soon as the device streams valid samples.
        questionnaire: ask the questionnaire at the end.
        resume: continue the session in ``out_dir`` at its next unfinished trial.
        seed: study seed (the design's seeds and trial order; 0 as ``cosurg study``).
        viewer: serve the page (False only for headless use from Python).
        host: address the viewer and the UDP device bind (127.0.0.1).
    """

    participant: str
    out_dir: Path
    device: str = "simulated"
    protocol: str = "full"
    task: int = 1
    mode: str = "auto"
    path: int = 1
    robot: str = "kinematic"
    port: int = 8080
    udp_port: int = 9870
    rate_hz: float = 100.0
    autostart: bool = False
    questionnaire: bool = True
    resume: bool = False
    seed: int = 0
    viewer: bool = True
    host: str = "127.0.0.1"
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "out_dir", Path(self.out_dir))
        participant_index(self.participant)
        if self.protocol not in ("full", "single"):
            raise ConfigError(f"--protocol: {self.protocol!r}; expected 'full' or 'single'")
        if self.task not in (1, 2):
            raise ConfigError(f"--task: {self.task!r}; expected 1 or 2")
        if self.mode not in ("none", "simple", "auto"):
            raise ConfigError(f"--mode: {self.mode!r}; expected none, simple or auto")
        if self.path not in (1, 2, 3, 4):
            raise ConfigError(f"--trial: {self.path!r}; expected a bundled path 1..4")
        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 2000.0):
            raise ConfigError(f"--rate-hz: {self.rate_hz!r}; expected 1..2000 Hz")
        name = self.device.partition(":")[0]
        if name not in ("udp", "spacemouse", "gamepad", "browser", "simulated", "replay"):
            raise ConfigError(f"--device: {self.device!r}; expected one of {', '.join(DEVICES)}")
        if self.questionnaire and not self.viewer:
            raise ConfigError("the questionnaire is answered in the page: it needs the viewer")


@dataclass(frozen=True)
class SessionResult:
    """What a session did: the database, and its trials done and aborted in this run."""

    db_path: Path
    n_trials: int
    n_done: int
    n_aborted: int
    answered: bool
    url: str
    report_path: Path | None = None


def participant_index(pid: str) -> int:
    """0-based participant index from the number an id ends in (``P01`` -> 0).

    Raises:
        ConfigError: the id is empty or does not end in a number >= 1.
    """
    m = re.fullmatch(r"[A-Za-z0-9_.-]*?(\d+)", str(pid))
    if not pid or m is None or int(m.group(1)) < 1:
        raise ConfigError(
            f"--participant: {pid!r}; expected an id that ends in the participant's number "
            "(P01, P02, ...): the number selects the counterbalanced order"
        )
    return int(m.group(1)) - 1
