"""Arbitration: how the dominance factor alpha of eq. (9) evolves, chosen by name.

* ``"none"``: alpha = 0, direct teleoperation.
* ``"simple"``: a constant alpha, 0.5 by default.
* ``"auto"``: fuzzy-modulated alpha (Sec. III-B): the rule set follows the distance
  d to the planned path (conservative for d <= 0.2 mm, moderate up to 0.4 mm,
  aggressive beyond), and alpha <- clip(alpha + Delta alpha, alpha_min, alpha_max).

Every policy keeps alpha in [alpha_min, alpha_max] within [0, 1] for every input: a
NaN Delta alpha leaves alpha unchanged, and a NaN alpha (which no policy produces)
is replaced by alpha_min. NaN inputs reach the fuzzy engine, which reads them as
the worst case (see :mod:`cosurg.control.fuzzy`); a NaN distance selects the
aggressive rules.

* ``"learned:FILE"``: a policy trained on ``cosurg/Arbitration-v0`` and exported to
  ``FILE`` (.npz), evaluated with NumPy (:mod:`cosurg.control.learned`).

The policies are small classes with the :class:`Arbitration` protocol, built by
:func:`make_arbitration` from the name in :class:`ArbitrationConfig`. Their
``update`` is called once per control period and allocates nothing.

Two registries: :data:`ARBITRATIONS` maps a plain name to a class built from the
config; :data:`ARBITRATION_FAMILIES` maps a prefix to a class, given as
``"module:Class"`` and imported only when used, built from the config and the
argument after the colon (``"learned:runs/policy.npz"``). Such a class also has a
``check(arg)`` static method that raises :class:`ConfigError` for a bad argument, so
a mode is validated where it enters (:func:`check_arbitration_mode`). A new
arbitration is one module and one line in one of the two registries.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Protocol

from cosurg.control.fuzzy import RULE_SETS, FuzzyConfig, MamdaniEngine, engine
from cosurg.errors import ConfigError


@dataclass(frozen=True)
class ArbitrationConfig:
    """Arbitration settings.

    Attributes:
        mode: ``"none"``, ``"simple"``, ``"auto"`` or ``"learned:FILE"``.
        alpha: the constant alpha of ``"simple"``, and the starting alpha of ``"auto"``
            unless ``alpha_start`` is set (the paper gives neither; starting where
            ``"simple"`` stays makes the two modes identical until the fuzzy rules
            first act).
        alpha_start: the starting alpha of ``"auto"``, in [0, 1]; None (default): ``alpha``.
        alpha_min: lower clip of alpha in ``"auto"``.
        alpha_max: upper clip of alpha in ``"auto"``.
        thresholds_mm: ``(t1, t2)`` rule-set thresholds on the distance to the path [mm].
        fuzzy: membership functions of the fuzzy engine.
    """

    mode: str = "auto"
    alpha: float = 0.5
    alpha_min: float = 0.0
    alpha_max: float = 1.0
    thresholds_mm: tuple[float, float] = (0.2, 0.4)
    fuzzy: FuzzyConfig = field(default_factory=FuzzyConfig)
    alpha_start: float | None = None

    def __post_init__(self) -> None:
        check_arbitration_mode(self.mode)
        if not 0.0 <= self.alpha_min <= self.alpha_max <= 1.0:
            raise ConfigError(
                "arbitration alpha_min, alpha_max: expected 0 <= alpha_min <= alpha_max <= 1, "
                f"got {self.alpha_min}, {self.alpha_max}"
            )
        if not 0.0 <= self.alpha <= 1.0:
            raise ConfigError(f"arbitration alpha: expected a value in [0, 1], got {self.alpha}")
        if self.alpha_start is not None and not 0.0 <= self.alpha_start <= 1.0:
            raise ConfigError(
                f"arbitration alpha_start: expected None or a value in [0, 1], "
                f"got {self.alpha_start}"
            )
        t1, t2 = self.thresholds_mm
        if not 0.0 <= t1 <= t2 < math.inf:
            raise ConfigError(
                "arbitration thresholds_mm: expected finite 0 <= t1 <= t2, "
                f"got {self.thresholds_mm}"
            )


class Arbitration(Protocol):
    """An arbitration policy: the initial alpha and its update once per period."""

    name: str
    rule_index: int
    """Rule set used by the last update, as an index into ``RULE_SETS``; -1 if none."""

    def initial_alpha(self) -> float: ...

    def update(self, alpha: float, e_deg: float, l_mm: float, d_mm: float) -> float:
        """New alpha from the current one, e_theta [deg], l [mm] and d [mm]."""
        ...


def clip_alpha(alpha: float, lo: float = 0.0, hi: float = 1.0) -> float:
    """``clip(alpha, lo, hi)`` as a float; NaN becomes ``lo``."""
    if not alpha >= lo:  # also NaN
        return lo
    return hi if alpha > hi else alpha


class NoArbitration:
    """``"none"``: alpha = 0 (direct teleoperation)."""

    name = "none"
    rule_index = -1

    def __init__(self, config: ArbitrationConfig) -> None:
        del config

    def initial_alpha(self) -> float:
        return 0.0

    def update(self, alpha: float, e_deg: float, l_mm: float, d_mm: float) -> float:
        return 0.0


class ConstantArbitration:
    """``"simple"``: alpha = ``config.alpha``, constant."""

    name = "simple"
    rule_index = -1

    def __init__(self, config: ArbitrationConfig) -> None:
        self._alpha = clip_alpha(config.alpha)

    def initial_alpha(self) -> float:
        return self._alpha

    def update(self, alpha: float, e_deg: float, l_mm: float, d_mm: float) -> float:
        return self._alpha


class FuzzyArbitration:
    """``"auto"``: alpha <- clip(alpha + Delta alpha(e, l; rules(d)), alpha_min, alpha_max)."""

    name = "auto"

    def __init__(self, config: ArbitrationConfig) -> None:
        self._engine: MamdaniEngine = engine(config.fuzzy)
        self._t1, self._t2 = (float(t) for t in config.thresholds_mm)
        self._lo, self._hi = float(config.alpha_min), float(config.alpha_max)
        start = config.alpha if config.alpha_start is None else config.alpha_start
        self._alpha0 = clip_alpha(start, self._lo, self._hi)
        self.rule_index = RULE_SETS.index("conservative")

    def initial_alpha(self) -> float:
        """Alpha at the start of a trial; also forgets the previous trial's rule set."""
        self.rule_index = RULE_SETS.index("conservative")
        return self._alpha0

    def update(self, alpha: float, e_deg: float, l_mm: float, d_mm: float) -> float:
        # Rule switching of Sec. III-B, as in fuzzy.rule_set_for_distance (NaN: far).
        if d_mm <= self._t1:
            r = 0
        elif d_mm <= self._t2:
            r = 1
        else:
            r = 2
        self.rule_index = r
        da = self._engine.delta_alpha_scalar(e_deg, l_mm, r)
        if da != da:
            da = 0.0
        return clip_alpha(clip_alpha(alpha, self._lo, self._hi) + da, self._lo, self._hi)


ARBITRATIONS: MappingProxyType[str, Callable[[ArbitrationConfig], Arbitration]] = MappingProxyType(
    {"none": NoArbitration, "simple": ConstantArbitration, "auto": FuzzyArbitration}
)
"""The arbitration policies by name."""


ARBITRATION_FAMILIES: MappingProxyType[str, str] = MappingProxyType(
    {"learned": "cosurg.control.learned:LearnedArbitration"}
)
"""Parametrised policies ``"PREFIX:ARG"``: prefix -> ``"module:Class"`` (imported on use)."""


def _family(prefix: str) -> Callable[..., Arbitration]:
    module, _, cls = ARBITRATION_FAMILIES[prefix].partition(":")
    return getattr(importlib.import_module(module), cls)  # type: ignore[no-any-return]


def check_arbitration_mode(mode: object) -> str:
    """``mode`` if it names an arbitration, else :class:`ConfigError` saying what is expected.

    A plain name must be in :data:`ARBITRATIONS`; ``"PREFIX:ARG"`` needs a prefix in
    :data:`ARBITRATION_FAMILIES` and an argument its class accepts (``learned:FILE``:
    a readable policy file).
    """
    if isinstance(mode, str) and mode in ARBITRATIONS:
        return mode
    if isinstance(mode, str) and ":" in mode:
        prefix, _, arg = mode.partition(":")
        if prefix in ARBITRATION_FAMILIES:
            _family(prefix).check(arg)  # type: ignore[attr-defined]
            return mode
    families = ", ".join(f"'{p}:...'" for p in ARBITRATION_FAMILIES)
    raise ConfigError(
        f"arbitration mode: expected one of {tuple(ARBITRATIONS)} or {families}, got {mode!r}"
    )


def is_arbitration_mode(mode: object) -> bool:
    """Whether :func:`check_arbitration_mode` accepts ``mode``."""
    try:
        check_arbitration_mode(mode)
    except ConfigError:
        return False
    return True


def make_arbitration(config: ArbitrationConfig | None = None) -> Arbitration:
    """The policy named by ``config.mode`` (the default configuration if omitted)."""
    config = config if config is not None else ArbitrationConfig()
    if config.mode in ARBITRATIONS:
        return ARBITRATIONS[config.mode](config)
    prefix, _, arg = config.mode.partition(":")
    return _family(prefix)(config, arg)
