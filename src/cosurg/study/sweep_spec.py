"""The spec of ``cosurg sweep``: dotted configuration paths and the axes to vary.

A **spec** (TOML) names configuration fields by dotted path and the values to try:

.. code-block:: toml

    [sweep]
    studies = 20                     # K studies per point (--studies overrides)
    seed = 0                         # (--seed overrides)

    [base]                           # applied to every point
    "study.participants" = 5

    [[axis]]                         # one field, a list of values: a line plot
    name = "reference"
    field = "task.reference"
    values = ["planned", "demonstration"]

    [[axis]]                         # fields that change together: a line plot
    name = "period"
    fields = ["task.period_s", "task.shared.horizon"]
    values = [[0.01, 10], [0.001, 100]]

    [[axis]]                         # a grid of two fields: a heat-map
    name = "alphas"
    grid = { "task.shared.arbitration.alpha" = [0.2, 0.5], "participants.noise_scale" = [1, 4] }

Dotted paths start at ``study`` (:class:`~cosurg.study.protocol.StudyConfig`'s own
fields), ``task`` (its ``task_config``, :class:`~cosurg.task.TaskConfig`, e.g.
``task.shared.horizon``) or ``participants``
(:class:`~cosurg.study.summary.ParticipantModel`). Each axis varies its fields around
the base, the others keep their base values; points with the same resolved
configuration are run once. Every field, type, range and grid is checked before any
work (:class:`~cosurg.errors.ConfigError` naming the spec, the axis and the field).
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, replace
from itertools import product
from pathlib import Path
from typing import Any

from cosurg.errors import ConfigError
from cosurg.study.protocol import StudyConfig
from cosurg.study.summary import ParticipantModel

__all__ = [
    "Axis",
    "Point",
    "Setup",
    "SweepSpec",
    "fmt_value",
    "get_field",
    "load_base",
    "load_spec",
    "set_field",
]

ROOTS = ("study", "task", "participants")


# ------------------------------------------------------------------ dotted paths
@dataclass(frozen=True)
class Setup:
    """A whole point's configuration: the study and how its participants are drawn."""

    study: StudyConfig = dataclasses.field(default_factory=StudyConfig)
    participants: ParticipantModel = dataclasses.field(default_factory=ParticipantModel)

    def to_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps({"study": self.study.to_dict(), **_pm(self.participants)}))


def _pm(p: ParticipantModel) -> dict[str, Any]:
    return {"participants": dataclasses.asdict(p)}


def _steps(path: str) -> list[str]:
    """The attribute steps from a :class:`Setup` of a dotted path."""
    head, *rest = path.split(".")
    if head == "task":
        return ["study", "task_config", *rest]
    return [head, *rest]


def _hint(cls: type, name: str) -> Any:
    return typing.get_type_hints(cls)[name]


def _coerce(value: Any, hint: Any, where: str) -> Any:
    """``value`` (from TOML) as the field's type, or ConfigError naming ``where``."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if type(None) in args and value == "none":
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, where)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0] if errors else f"{where}: got {value!r}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{where}: expected one of {args}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected a list of {len(args)} values, got {value!r}")
        return tuple(
            _coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if hint in (str, bool):
        if not isinstance(value, hint):
            raise ConfigError(f"{where}: expected a {hint.__name__}, got {value!r}")
        return value
    if dataclasses.is_dataclass(hint):
        names = ", ".join(f.name for f in dataclasses.fields(hint))
        raise ConfigError(f"{where}: is a section; name one of its fields ({names})")
    raise ConfigError(f"{where}: this field cannot be swept (type {hint})")


def set_field(setup: Setup, path: str, value: Any, where: str = "") -> Setup:
    """``setup`` with the field at dotted ``path`` set (validated, as the dataclasses do).

    Raises:
        ConfigError: unknown field, wrong type, or a value its configuration rejects.
    """
    label = f"{where}{path}"
    parts = path.split(".")
    if parts[0] not in ROOTS or len(parts) < 2 or parts[:2] == ["study", "task_config"]:
        raise ConfigError(
            f"{label}: expected a dotted path to a field, starting with {', '.join(ROOTS)} "
            "(task.* is the study's task_config)"
        )
    steps = _steps(path)
    offset = len(steps) - len(parts)  # task.x is study.task_config.x

    def rebuild(obj: Any, i: int) -> Any:
        name = steps[i]
        fields = {f.name for f in dataclasses.fields(obj)}
        if name not in fields:
            at = ".".join(parts[: max(1, i - offset)])
            raise ConfigError(
                f"{label}: unknown field {name!r} (the fields of {at}: {', '.join(sorted(fields))})"
            )
        if i == len(steps) - 1:
            new = _coerce(value, _hint(type(obj), name), label)
        else:
            child = getattr(obj, name)
            if not dataclasses.is_dataclass(child):
                raise ConfigError(f"{label}: {name!r} is a value, not a section")
            new = rebuild(child, i + 1)
        try:
            return replace(obj, **{name: new})
        except ConfigError as e:
            raise ConfigError(f"{label} = {value!r}: {e}") from None
        except (TypeError, ValueError) as e:
            raise ConfigError(f"{label} = {value!r}: {e}") from None

    return rebuild(setup, 0)  # type: ignore[no-any-return]


def get_field(setup: Setup, path: str) -> Any:
    obj: Any = setup
    for s in _steps(path):
        obj = getattr(obj, s)
    return obj


# ------------------------------------------------------------------ the spec
@dataclass(frozen=True)
class Point:
    """One configuration of a sweep (its studies share it, with their own seeds)."""

    index: int
    setup: Setup
    label: str


@dataclass(frozen=True)
class Axis:
    """One axis: its fields, the value tuple of each step and the point each gives.

    ``kind`` is ``list`` (one field), ``linked`` (fields that change together) or
    ``grid`` (the product of the fields' values; ``shape`` is its size per field).
    """

    name: str
    kind: str
    fields: tuple[str, ...]
    values: tuple[tuple[Any, ...], ...]
    points: tuple[int, ...]
    shape: tuple[int, ...]


@dataclass(frozen=True)
class SweepSpec:
    """A checked sweep: its points (unique configurations) and axes."""

    path: Path
    studies: int
    seed: int
    base: Mapping[str, Any]
    points: tuple[Point, ...]
    axes: tuple[Axis, ...]


def fmt_value(v: Any) -> str:
    return json.dumps(v) if isinstance(v, list | tuple) else str(v)


def _positive_int(v: Any, where: str, lo: int = 1) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ConfigError(f"{where}: expected an integer >= {lo}, got {v!r}")
    return v


def load_spec(path: str | Path, studies: int | None = None, seed: int | None = None) -> SweepSpec:
    """Read and check a sweep spec; every point's configuration is built here.

    Args:
        path: the TOML file.
        studies: K studies per point (overrides ``[sweep] studies``; default 10).
        seed: the sweep seed (overrides ``[sweep] seed``; default 0).

    Raises:
        ConfigError: unreadable TOML, an unknown key, field, type or value, an axis
            without values, or an empty grid; the message names the file and field.
    """
    p = Path(path)
    doc = _read_toml(p)
    k, s, setup = _head(p, doc, studies, seed)
    raw_axes = doc.get("axis", [])
    if not isinstance(raw_axes, list) or not raw_axes:
        raise ConfigError(f"{p}: no [[axis]]: a sweep needs at least one axis")
    points: list[Point] = []
    index: dict[str, int] = {}

    def point(st: Setup, label: str) -> int:
        key = json.dumps(st.to_dict(), sort_keys=True)
        if key not in index:
            index[key] = len(points)
            points.append(Point(len(points), st, label))
        return index[key]

    axes = []
    names: set[str] = set()
    for n, ax in enumerate(raw_axes):
        name = str(ax.get("name", f"axis{n + 1}"))
        where = f"{p}: axis {name!r}: "
        if name in names:
            raise ConfigError(f"{where}a second axis of this name")
        names.add(name)
        extra = set(ax) - {"name", "field", "fields", "values", "grid"}
        if extra:
            raise ConfigError(f"{where}unknown key(s) {sorted(extra)}")
        if "grid" in ax:
            grid = ax["grid"]
            if not isinstance(grid, dict) or not grid:
                raise ConfigError(
                    f"{where}grid: expected a table of field = [values], got {grid!r}"
                )
            for f, vs in grid.items():
                if not isinstance(vs, list) or not vs:
                    raise ConfigError(f"{where}{f}: empty grid (expected a non-empty list)")
            fields = tuple(grid)
            values = tuple(product(*grid.values()))
            kind, shape = "grid", tuple(len(v) for v in grid.values())
        elif "field" in ax:
            vs = ax.get("values")
            if not isinstance(vs, list) or not vs:
                raise ConfigError(f"{where}{ax['field']}: empty values (expected a non-empty list)")
            fields, values, kind, shape = (
                (ax["field"],),
                tuple((v,) for v in vs),
                "list",
                (len(vs),),
            )
        elif "fields" in ax:
            fields = tuple(ax["fields"])
            vs = ax.get("values")
            if not isinstance(vs, list) or not vs:
                raise ConfigError(f"{where}{', '.join(fields)}: empty values")
            for v in vs:
                if not isinstance(v, list) or len(v) != len(fields):
                    raise ConfigError(
                        f"{where}values: expected lists of {len(fields)} values "
                        f"({', '.join(fields)}), got {v!r}"
                    )
            values, kind, shape = tuple(tuple(v) for v in vs), "linked", (len(vs),)
        else:
            raise ConfigError(f"{where}expected 'field' + 'values', 'fields' + 'values' or 'grid'")
        ids = []
        for combo in values:
            st = setup
            for f, v in zip(fields, combo, strict=True):
                st = set_field(st, str(f), v, where)
            label = ", ".join(f"{f}={fmt_value(v)}" for f, v in zip(fields, combo, strict=True))
            ids.append(point(st, label))
        axes.append(Axis(name, kind, fields, values, tuple(ids), shape))
    return SweepSpec(p, k, s, dict(doc.get("base", {})), tuple(points), tuple(axes))


def _read_toml(p: Path) -> dict[str, Any]:
    try:
        doc = tomllib.loads(p.read_text())
    except OSError as e:
        raise ConfigError(f"{p}: cannot read the spec ({e.strerror})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML ({e})") from None
    unknown = set(doc) - {"sweep", "base", "axis"}
    if unknown:
        raise ConfigError(f"{p}: unknown section(s) {sorted(unknown)}; expected sweep, base, axis")
    return doc


def _head(
    p: Path, doc: Mapping[str, Any], studies: int | None, seed: int | None
) -> tuple[int, int, Setup]:
    """K, the seed and the base setup of a spec (command-line values win)."""
    head = doc.get("sweep", {})
    bad = set(head) - {"studies", "seed", "name", "description"}
    if bad:
        raise ConfigError(f"{p}: [sweep] unknown key(s) {sorted(bad)}; expected studies, seed")
    k = _positive_int(studies if studies is not None else head.get("studies", 10), "--studies")
    s = seed if seed is not None else head.get("seed", 0)
    if isinstance(s, bool) or not isinstance(s, int) or not 0 <= s < 2**63:
        raise ConfigError(f"{p}: seed: expected an integer in [0, 2**63), got {s!r}")
    setup = Setup()
    for f, v in doc.get("base", {}).items():
        setup = set_field(setup, f, v, f"{p}: [base] ")
    return k, int(s), setup


def load_base(path: str | Path) -> Setup:
    """The ``[base]`` configuration of a spec (its axes, if any, are not used here).

    Raises:
        ConfigError: as :func:`load_spec`.
    """
    p = Path(path)
    return _head(p, _read_toml(p), 1, 0)[2]
