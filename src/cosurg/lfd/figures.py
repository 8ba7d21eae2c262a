"""Fig. 6: learning curves of the eq. (12) return for linear and deep MaxEnt IRL."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

from cosurg.lfd.history import IRLHistory

if TYPE_CHECKING:
    from matplotlib.figure import Figure

_LABELS = {"deep": "MaxEnt Deep IRL", "linear": "MaxEnt IRL"}


def plot_learning_curves(histories: Mapping[str, IRLHistory], title: str = "") -> Figure:
    """The return-per-episode curves, one line per algorithm; the caller saves the figure.

    Args:
        histories: algorithm name (``deep``, ``linear`` or any label) -> its history.
        title: axes title.
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 3.6), layout="constrained")
    ax = fig.add_subplot()
    for name, h in histories.items():
        ax.plot(h.episode, h.returns, label=_LABELS.get(name, name), lw=1.2)
    ax.set_xlabel("episode (sampled) / iteration (exact)")
    ax.set_ylabel("return, eq. (12)")
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    return fig
