"""Control: human-motion prediction, fuzzy dominance modulation, arbitration, the tick.

* :mod:`~cosurg.control.prediction`: LMS adaptive filter (eq. 10-11), constant velocity.
* :mod:`~cosurg.control.fuzzy`: exact Mamdani inference of Table I (Sec. III-B).
* :mod:`~cosurg.control.arbitration`: the ``none | simple | auto`` policies for alpha.
* :mod:`~cosurg.control.shared`: :class:`SharedController`, eq. (9) and Algorithm 2.
"""

from cosurg.control.arbitration import (
    ARBITRATIONS,
    Arbitration,
    ArbitrationConfig,
    make_arbitration,
)
from cosurg.control.fuzzy import (
    RULE_SETS,
    FuzzyConfig,
    MamdaniEngine,
    delta_alpha,
    rule_set_for_distance,
)
from cosurg.control.prediction import (
    ConstantVelocityPredictor,
    LMSConfig,
    LMSPredictor,
    LMSState,
    Predictor,
)
from cosurg.control.shared import SharedControlConfig, SharedController, blend

__all__ = [
    "ARBITRATIONS",
    "RULE_SETS",
    "Arbitration",
    "ArbitrationConfig",
    "ConstantVelocityPredictor",
    "FuzzyConfig",
    "LMSConfig",
    "LMSPredictor",
    "LMSState",
    "MamdaniEngine",
    "Predictor",
    "SharedControlConfig",
    "SharedController",
    "blend",
    "delta_alpha",
    "make_arbitration",
    "rule_set_for_distance",
]
