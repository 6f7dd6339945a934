"""The report's figure style: matplotlib without a display, how a figure is written, and the
colours (and legend) of the variants and of the seeds in a panel."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def _plt() -> Any:
    """pyplot on the Agg backend: figures are written to files, never shown."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, p: Path) -> Path:
    """Lay out ``fig``, write it to ``p`` and free it."""
    fig.tight_layout()
    fig.savefig(p)
    _plt().close(fig)
    return p


_COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf"]
#: Past this many seeds in one panel the per-seed figures take a colour each from tab20 and put
#: their legend beside the axes: 7 repeating colours and a legend over the lines say nothing.
_MANY_SEEDS = len(_COLOURS)


def _seed_colour(k: int, n: int) -> str:
    """The colour of the ``k``-th of ``n`` seeds in a per-seed panel (distinct up to 20)."""
    if n <= _MANY_SEEDS:
        return _COLOURS[k % len(_COLOURS)]
    from matplotlib import colormaps
    from matplotlib.colors import to_hex

    return to_hex(colormaps["tab20"](k % 20))


def _seed_legend(ax: Any, n: int) -> None:
    """A per-seed panel's legend: inside the axes for a few seeds, beside them for many."""
    if n <= _MANY_SEEDS:
        ax.legend(fontsize=7, loc="best")
    else:
        ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
                  ncol=1 if n <= 18 else 2)
