"""The study design of the paper (Sec. IV-B): participants, tasks, modes, trials, seeds.

Every participant P1..Pn does **Task 1** (no disturbance), then **Task 2** (a step
disturbance at t = 3 s). Each task runs the three modes (none, simple, auto) as blocks,
and each block runs one trial on each bundled path (4 trials), so a default session is
2 x 3 x 4 = 24 trials and the default study (5 participants) 120.

Counterbalancing. The order of the mode blocks follows a **balanced Latin square**
(Williams 1949, Aust. J. Sci. Res. A 2:149): for 3 modes it has 6 rows, all six
permutations, built as the cyclic square on the first row (0, 1, 2) followed by its
mirror image. Each mode comes in each position twice, and each mode immediately
precedes each other mode twice (first-order carry-over balanced). Rows cycle over the
participants (P1 row 1, ..., P7 row 1 again) and a participant keeps its row in both
tasks. The first three rows alone form a Latin square, so P1-P3 are fully
position-balanced; 5 participants use 5 of the 6 rows, so the carry-over balance is
complete only for multiples of 6 participants. The order of the trials (paths)
inside a block is a seeded permutation.

Seeds. Every random choice is derived from the study seed by
``np.random.SeedSequence(seed, spawn_key=(purpose, participant, task, mode[, path]))``,
a pure function of the trial's identity. Results therefore do not depend on the order
in which trials are executed, on the number of worker processes, or on where a resumed
run starts. The participants' parameters are ``sample_participants(n, seed)``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cosurg.errors import ConfigError, DataError
from cosurg.lfd import IRLConfig
from cosurg.task.trajectory_follow import TaskConfig

__all__ = [
    "LIKERT_STATEMENTS",
    "MODES",
    "TASKS",
    "LikertAnswer",
    "StudyConfig",
    "TrialPlan",
    "balanced_latin_square",
    "design",
    "mode_order",
    "trial_seed",
]

MODES: tuple[str, ...] = ("none", "simple", "auto")
TASKS: tuple[int, ...] = (1, 2)  # 1: no disturbance, 2: step disturbance

LIKERT_STATEMENTS: dict[str, str] = {
    "efficiency": "I could reach the target in one go",
    "performance": "I could follow the path",
}
"""The paper's two 5-point Likert statements (Sec. IV-C), by key."""


@dataclass(frozen=True)
class LikertAnswer:
    """One answer of a real participant to one of the paper's Likert statements.

    Attributes:
        participant: participant id.
        mode: the mode the answer is about (``none``, ``simple`` or ``auto``).
        after_trials: number of trials done when answering (the horizontal axis of
            the paper's Fig. 9), or the session index; >= 1.
        statement: ``efficiency`` ('I could reach the target in one go') or
            ``performance`` ('I could follow the path').
        score: 1 (strongly disagree) .. 5 (strongly agree).

    Raises:
        DataError: a field is out of range or of the wrong type.
    """

    participant: str
    mode: str
    after_trials: int
    statement: str
    score: int

    def __post_init__(self) -> None:
        if not isinstance(self.participant, str) or not self.participant:
            raise DataError(
                f"LikertAnswer.participant: expected a non-empty id, got {self.participant!r}"
            )
        if self.mode not in MODES:
            raise DataError(f"LikertAnswer.mode: expected one of {MODES}, got {self.mode!r}")
        if not _is_int(self.after_trials) or self.after_trials < 1:
            raise DataError(
                f"LikertAnswer.after_trials: expected an integer >= 1, got {self.after_trials!r}"
            )
        if self.statement not in LIKERT_STATEMENTS:
            raise DataError(
                f"LikertAnswer.statement: expected one of {tuple(LIKERT_STATEMENTS)}, "
                f"got {self.statement!r}"
            )
        if not _is_int(self.score) or not 1 <= self.score <= 5:
            raise DataError(f"LikertAnswer.score: expected an integer 1..5, got {self.score!r}")


def _is_int(x: object) -> bool:
    return isinstance(x, int | np.integer) and not isinstance(x, bool)


# First element of every spawn key: what the derived seed is for.
_PURPOSE_TRIAL = 0
_PURPOSE_ORDER = 1


@dataclass(frozen=True)
class StudyConfig:
    """Everything that determines a study's results (stored in the database).

    Attributes:
        participants: number of simulated participants P1..Pn (>= 1).
        seed: study seed; every other seed is derived from it.
        paths: bundled demonstrations (1..4) used as trial paths, one trial each.
        tasks: tasks to run, a subset of (1, 2) (1 = no disturbance, 2 = disturbance).
        task_config: the trial configuration (period, time limit, disturbance, ...).
        irl: configuration of the exact IRL runs; the deep one gives the planned path.
        curve_episodes_deep: Q-learning episodes of the sampled deep run (Fig. 6).
        curve_episodes_linear: Q-learning episodes of the sampled linear run (Fig. 6).
        ldlj_lowpass_hz: cut-off [Hz] of the zero-phase low-pass the study applies to
            the tool speed before LDLJ (:func:`cosurg.study.metrics.ldlj`), or None for
            the unfiltered standard formula. 5 Hz keeps voluntary motion and removes
            the simulated tremor (8-12 Hz), which LDLJ would otherwise mostly measure.
    """

    participants: int = 5
    seed: int = 0
    paths: tuple[int, ...] = (1, 2, 3, 4)
    tasks: tuple[int, ...] = TASKS
    task_config: TaskConfig = field(default_factory=TaskConfig)
    irl: IRLConfig = field(default_factory=IRLConfig)
    curve_episodes_deep: int = 1000
    curve_episodes_linear: int = 5000
    ldlj_lowpass_hz: float | None = 5.0

    def __post_init__(self) -> None:
        lp = self.ldlj_lowpass_hz
        if lp is not None:
            nyquist = 0.5 / self.task_config.period_s
            if isinstance(lp, bool) or not isinstance(lp, int | float) or not (0.0 < lp < nyquist):
                raise ConfigError(
                    f"ldlj_lowpass_hz: expected None or a value in (0, {nyquist:g}) Hz "
                    f"(below fs/2), got {lp!r}"
                )
        object.__setattr__(self, "paths", tuple(int(p) for p in self.paths))
        object.__setattr__(self, "tasks", tuple(int(t) for t in self.tasks))
        if int(self.participants) < 1:
            raise ConfigError(f"participants: expected >= 1, got {self.participants}")
        if not 0 <= int(self.seed) < 2**63:
            raise ConfigError(f"seed: expected an integer in [0, 2**63), got {self.seed}")
        if (
            not self.paths
            or len(set(self.paths)) != len(self.paths)
            or not all(1 <= p <= 4 for p in self.paths)
        ):
            raise ConfigError(f"paths: expected distinct bundled paths in 1..4, got {self.paths}")
        if (
            not self.tasks
            or len(set(self.tasks)) != len(self.tasks)
            or not set(self.tasks) <= set(TASKS)
        ):
            raise ConfigError(f"tasks: expected distinct values from {TASKS}, got {self.tasks}")
        for name in ("curve_episodes_deep", "curve_episodes_linear"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"{name}: expected >= 1, got {getattr(self, name)}")
        if self.irl.estimator != "exact":
            raise ConfigError(
                f"irl.estimator: the planned path uses the exact estimator, got "
                f"{self.irl.estimator!r} (the sampled runs are set by curve_episodes_*)"
            )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready resolved configuration (tuples become lists)."""
        return asdict(self)


@dataclass(frozen=True)
class TrialPlan:
    """One planned trial.

    Attributes:
        id: 1-based position in the study's canonical order (participant-major, then
            ``order``); the database's trial id.
        participant: "P1".."Pn".
        task: 1 (no disturbance) or 2 (step disturbance).
        mode: "none", "simple" or "auto".
        path: bundled path index 1..4 (the paper's "trial 1..4").
        order: 1-based position in the participant's session.
        seed: the trial's seed (uint32), a function of its identity only.
    """

    id: int
    participant: str
    task: int
    mode: str
    path: int
    order: int
    seed: int

    @property
    def disturbance(self) -> bool:
        """Task 2 has the step disturbance."""
        return self.task == 2


def balanced_latin_square(n: int) -> NDArray[np.int64]:
    """Williams' balanced Latin square of n treatments.

    Row 0 is 0, 1, n-1, 2, n-2, ...; row i adds i (mod n). For odd n the mirrored rows
    follow, since n rows cannot balance carry-over then.

    Returns:
        (n, n) for even n, (2n, n) for odd n: each row a permutation of 0..n-1, each
        treatment equally often in each column, each ordered pair (a, b), a != b,
        equally often adjacent.
    """
    if n < 1:
        raise ConfigError(f"balanced_latin_square: n must be >= 1, got {n}")
    first = [0]
    lo, hi = 1, n - 1
    while len(first) < n:
        first.append(lo)
        lo += 1
        if len(first) < n:
            first.append(hi)
            hi -= 1
    square = (np.asarray(first)[None, :] + np.arange(n)[:, None]) % n
    if n % 2:
        square = np.vstack([square, square[:, ::-1]])
    return square.astype(np.int64)


def mode_order(participant_index: int, modes: tuple[str, ...] = MODES) -> tuple[str, ...]:
    """Mode block order of participant ``participant_index`` (0-based): its Latin row."""
    square = balanced_latin_square(len(modes))
    return tuple(modes[i] for i in square[participant_index % square.shape[0]])


def _seed_sequence(seed: int, *key: int) -> np.random.SeedSequence:
    return np.random.SeedSequence(int(seed), spawn_key=tuple(int(k) for k in key))


def trial_seed(seed: int, participant_index: int, task: int, mode: str, path: int) -> int:
    """Seed of one trial (uint32): a hash of the study seed and the trial's identity.

    ``path`` is the bundled path index; the spawn key is unchanged by its rename from
    ``trial``, so every seed is the same as before.
    """
    ss = _seed_sequence(seed, _PURPOSE_TRIAL, participant_index, task, MODES.index(mode), path)
    return int(ss.generate_state(1, np.uint32)[0])


def _trial_order(config: StudyConfig, participant_index: int, task: int, mode: str) -> list[int]:
    ss = _seed_sequence(config.seed, _PURPOSE_ORDER, participant_index, task, MODES.index(mode))
    perm = np.random.default_rng(ss).permutation(len(config.paths))
    return [config.paths[i] for i in perm]


def design(config: StudyConfig) -> tuple[TrialPlan, ...]:
    """All trials of the study in canonical order (by participant, then session order).

    Returns:
        ``participants * len(tasks) * 3 * len(paths)`` plans; ``plan.id`` is 1-based.
    """
    plans: list[TrialPlan] = []
    for p in range(int(config.participants)):
        order = 0
        for task in config.tasks:
            for mode in mode_order(p):
                for path in _trial_order(config, p, task, mode):
                    order += 1
                    plans.append(
                        TrialPlan(
                            id=len(plans) + 1,
                            participant=f"P{p + 1}",
                            task=task,
                            mode=mode,
                            path=path,
                            order=order,
                            seed=trial_seed(config.seed, p, task, mode, path),
                        )
                    )
    return tuple(plans)
