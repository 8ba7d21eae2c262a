"""One export convention: every package has a docstring and an ``__all__`` whose names resolve."""

from __future__ import annotations

import importlib
import pkgutil
import subprocess
import sys

import pytest

import cosurg

PACKAGES = sorted(m.name for m in pkgutil.walk_packages(cosurg.__path__, "cosurg.") if m.ispkg) + [
    "cosurg"
]


@pytest.mark.parametrize("name", PACKAGES)
def test_all_is_complete_and_resolves(name: str) -> None:
    pkg = importlib.import_module(name)
    assert pkg.__doc__, f"{name} has no docstring listing its modules"
    exported = getattr(pkg, "__all__", None)
    assert isinstance(exported, list), f"{name} has no __all__ list"
    assert len(set(exported)) == len(exported), f"{name}.__all__ repeats a name"
    for attr in exported:
        assert getattr(pkg, attr) is not None, f"{name}.{attr}"


def test_unknown_lazy_name_is_an_attribute_error() -> None:
    import cosurg.task

    with pytest.raises(AttributeError, match="'cosurg.task' has no attribute 'nope'"):
        cosurg.task.nope  # noqa: B018


def test_import_cosurg_stays_light() -> None:
    code = (
        "import sys, cosurg, cosurg.task, cosurg.study; "
        "heavy = [m for m in ('matplotlib', 'scipy.stats', 'numba', 'mujoco', 'viser', 'ray') "
        "if m in sys.modules]; print(heavy)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
