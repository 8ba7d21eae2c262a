"""The study design of the paper (Sec. IV-B): participants, tasks, modes, trials, seeds.

Every participant P1..Pn does **Task 1** (no disturbance), then **Task 2** (a step
disturbance at t = 3 s). Each task runs the three modes (none, simple, auto) as blocks,
and each block runs one trial on each bundled path (4 trials), so a default session is
2 x 3 x 4 = 24 trials and the default study (5 participants) 120.

Modes. ``StudyConfig.modes`` lists the arbitration modes the study compares, by default
the paper's three (:data:`MODES`); any mode of the arbitration registry can be added,
e.g. ``learned:runs/policy.npz``. A study names each mode by its **label**
(:func:`mode_label`): the paper's modes as they are, ``learned:FILE`` as
``learned:<file stem>``, which is what the database, the statistics and the report
show; the file's SHA-256 is part of the stored configuration, so ``--resume`` refuses a
different file under the same name.

Counterbalancing. The order of the mode blocks follows a **balanced Latin square**
(Williams 1949, Aust. J. Sci. Res. A 2:149): for 3 modes it has 6 rows, all six
permutations, built as the cyclic square on the first row (0, 1, 2) followed by its
mirror image. Each mode comes in each position twice, and each mode immediately
precedes each other mode twice (first-order carry-over balanced). Rows cycle over the
participants (P1 row 1, ..., P7 row 1 again) and a participant keeps its row in both
tasks. The first three rows alone form a Latin square, so P1-P3 are fully
position-balanced; 5 participants use 5 of the 6 rows, so the carry-over balance is
complete only for multiples of 6 participants. For any other number of modes the
same construction is used: for 4 modes Williams' square has 4 rows (row 0 is
0, 1, 3, 2), each mode in each position once and each ordered pair adjacent once, so
the design is balanced for multiples of 4 participants. The order of the trials
(paths) inside a block is a seeded permutation.

Seeds. Every random choice is derived from the study seed by
``np.random.SeedSequence(seed, spawn_key=(purpose, participant, task, mode[, path]))``,
a pure function of the trial's identity. Results therefore do not depend on the order
in which trials are executed, on the number of worker processes, or on where a resumed
run starts. The participants' parameters are ``sample_participants(n, seed)``. A mode
enters the key by :func:`mode_seed_index`: 0, 1, 2 for none, simple, auto (as always),
and for any other mode a 64-bit hash of its label, plus 3; so adding a mode to a study
changes no seed, and no result, of the others.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cosurg.control.arbitration import ARBITRATION_FAMILIES, check_arbitration_mode
from cosurg.errors import ConfigError, DataError
from cosurg.lfd import IRLConfig
from cosurg.task.config import TaskConfig

__all__ = [
    "LIKERT_STATEMENTS",
    "MODES",
    "TASKS",
    "LikertAnswer",
    "StudyConfig",
    "TrialPlan",
    "balanced_latin_square",
    "design",
    "is_mode_label",
    "mode_label",
    "mode_order",
    "mode_seed_index",
    "parse_modes",
    "trial_seed",
]

MODES: tuple[str, ...] = ("none", "simple", "auto")
"""The paper's three modes (Table I), the default ``StudyConfig.modes``."""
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
        mode: the label of the mode the answer is about (``none``, ``simple``, ``auto``,
            or an added mode's label such as ``learned:policy``, :func:`is_mode_label`).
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
        if not is_mode_label(self.mode):
            raise DataError(
                f"LikertAnswer.mode: expected one of {MODES} or a label 'PREFIX:NAME' with "
                f"PREFIX in {tuple(ARBITRATION_FAMILIES)}, got {self.mode!r}"
            )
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


def mode_label(mode: str) -> str:
    """The name a study gives an arbitration mode: ``learned:runs/p.npz`` -> ``learned:p``.

    The paper's modes are their own labels; a family mode ``PREFIX:FILE`` is
    ``PREFIX:<stem of FILE>``.
    """
    if mode in MODES or ":" not in mode:
        return mode
    prefix, _, arg = mode.partition(":")
    return f"{prefix}:{Path(arg).stem}"


def is_mode_label(label: object) -> bool:
    """Whether ``label`` can name a study mode: a paper mode, or ``PREFIX:NAME`` of a family."""
    if not isinstance(label, str):
        return False
    if label in MODES:
        return True
    prefix, sep, name = label.partition(":")
    return bool(sep) and prefix in ARBITRATION_FAMILIES and bool(name)


def mode_seed_index(label: str) -> int:
    """A mode's element of the seed spawn keys: its index in :data:`MODES`, else
    3 + the first 8 bytes (big-endian) of the SHA-256 of its label."""
    if label in MODES:
        return MODES.index(label)
    return 3 + int.from_bytes(hashlib.sha256(label.encode("utf-8")).digest()[:8], "big")


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def parse_modes(text: str) -> tuple[str, ...]:
    """``"none,simple,auto,learned:FILE"`` -> its modes (stripped; empty items rejected).

    Raises:
        ConfigError: an empty item.
    """
    items = tuple(m.strip() for m in str(text).split(","))
    if not all(items):
        raise ConfigError(
            f"--modes: expected a comma-separated list of arbitration modes, got {text!r}"
        )
    return items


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
        modes: the arbitration modes compared, in block and table order (default the
            paper's :data:`MODES`); any registered mode, e.g. ``learned:FILE``. Distinct
            labels (:func:`mode_label`) are required. The stored configuration
            (:meth:`to_dict`) holds the labels and, in ``mode_sha256``, each file's hash.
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
    modes: tuple[str, ...] = MODES
    mode_sha256: tuple[tuple[str, str], ...] = field(
        init=False, repr=False, compare=False, default=()
    )
    """(label, SHA-256 of the file) of every family mode, computed from the files."""

    def __post_init__(self) -> None:
        self._check_modes()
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

    def _check_modes(self) -> None:
        modes = (self.modes,) if isinstance(self.modes, str) else tuple(self.modes)
        if not modes or not all(isinstance(m, str) for m in modes):
            raise ConfigError(f"modes: expected one or more arbitration modes, got {self.modes!r}")
        labels: dict[str, str] = {}
        hashes = []
        for m in modes:
            try:
                check_arbitration_mode(m)
            except ConfigError as err:
                raise ConfigError(f"modes: {m!r}: {err}") from None
            label = mode_label(m)
            if label in labels:
                same = "" if labels[label] == m else f" ({labels[label]!r} and {m!r})"
                raise ConfigError(
                    f"modes: {label!r} given twice{same}; each mode needs a distinct name "
                    "(a learned mode is named by its file's stem)"
                )
            labels[label] = m
            if label != m:
                hashes.append((label, _file_sha256(Path(m.partition(":")[2]))))
        object.__setattr__(self, "modes", modes)
        object.__setattr__(self, "mode_sha256", tuple(hashes))

    @property
    def mode_labels(self) -> tuple[str, ...]:
        """The modes' labels (:func:`mode_label`), in order: the modes of the design."""
        return tuple(mode_label(m) for m in self.modes)

    def arbitration_mode(self, label: str) -> str:
        """The arbitration mode (``learned:FILE``) a study mode label stands for."""
        for m in self.modes:
            if mode_label(m) == label:
                return m
        raise ConfigError(f"mode {label!r}: not a mode of this study {self.mode_labels}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready resolved configuration (tuples become lists).

        ``modes`` holds the labels (``learned:policy``, not the file's path, which may
        be given differently on resume) and ``mode_sha256`` maps the label of each
        file-backed mode to its file's SHA-256.
        """
        d = asdict(self)
        d["modes"] = list(self.mode_labels)
        d["mode_sha256"] = dict(self.mode_sha256)
        return d


@dataclass(frozen=True)
class TrialPlan:
    """One planned trial.

    Attributes:
        id: 1-based position in the study's canonical order (participant-major, then
            ``order``); the database's trial id.
        participant: "P1".."Pn".
        task: 1 (no disturbance) or 2 (step disturbance).
        mode: the mode's label: "none", "simple", "auto" or an added one
            (``StudyConfig.mode_labels``, e.g. "learned:policy").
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

    ``mode`` is the mode's label (:func:`mode_seed_index`).

    ``path`` is the bundled path index; the spawn key is unchanged by its rename from
    ``trial``, so every seed is the same as before.
    """
    ss = _seed_sequence(seed, _PURPOSE_TRIAL, participant_index, task, mode_seed_index(mode), path)
    return int(ss.generate_state(1, np.uint32)[0])


def _trial_order(config: StudyConfig, participant_index: int, task: int, mode: str) -> list[int]:
    ss = _seed_sequence(config.seed, _PURPOSE_ORDER, participant_index, task, mode_seed_index(mode))
    perm = np.random.default_rng(ss).permutation(len(config.paths))
    return [config.paths[i] for i in perm]


def design(config: StudyConfig) -> tuple[TrialPlan, ...]:
    """All trials of the study in canonical order (by participant, then session order).

    Returns:
        ``participants * len(tasks) * len(modes) * len(paths)`` plans; ``plan.id`` is
        1-based; ``plan.mode`` is the mode's label.
    """
    plans: list[TrialPlan] = []
    labels = config.mode_labels
    for p in range(int(config.participants)):
        order = 0
        for task in config.tasks:
            for mode in mode_order(p, labels):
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
