"""Lazy package exports (PEP 562): the one way a package defers its heavy imports.

Every package's ``__init__`` lists its modules in its docstring and has a complete,
sorted ``__all__``. Packages whose modules are cheap import their names eagerly;
those whose modules pull heavy dependencies (Gymnasium, SciPy statistics,
matplotlib, viser, ROS) name them through :func:`lazy` instead.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from types import ModuleType
from typing import Any


def lazy_module(
    name: str, check: Callable[[ModuleType], None] | None = None
) -> Callable[[], ModuleType]:
    """A function that returns module ``name``, importing it on its first call (a module
    of numba kernels: ``import cosurg`` must not import numba). ``check(module)`` runs
    once, after the import."""
    cache: list[ModuleType] = []

    def get() -> ModuleType:
        if not cache:
            module = importlib.import_module(name)
            if check is not None:
                check(module)
            cache.append(module)
        return cache[0]

    get.__doc__ = f"``{name}``, imported on first use (it imports numba)."
    return get


def lazy(
    package: str, where: Mapping[str, str], namespace: dict[str, Any]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``__getattr__`` and ``__dir__`` for ``package``, importing ``name`` from
    ``package.where[name]`` on first use and caching it in ``namespace``."""

    def __getattr__(name: str) -> Any:
        try:
            module = where[name]
        except KeyError:
            raise AttributeError(f"module {package!r} has no attribute {name!r}") from None
        value = getattr(importlib.import_module(f"{package}.{module}"), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(where))

    return __getattr__, __dir__
