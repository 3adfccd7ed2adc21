"""Plots to PNG files with matplotlib's object API (no global pyplot state): loss curves, bar charts."""
from __future__ import annotations

import numpy as np


def plot_lines(path, panels: dict, xlabel: str, title: str):
    """Line plots to a PNG, one panel per ``{ylabel: values}`` entry, side by side
    (matplotlib's object API; no global pyplot state)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from mirefine.core.io import atomic_path

    fig = Figure(figsize=(4.2 * len(panels), 3.4), dpi=120)
    FigureCanvasAgg(fig)
    for k, (ylabel, values) in enumerate(panels.items()):
        ax = fig.add_subplot(1, len(panels), k + 1)
        ax.plot(np.arange(len(values)), values)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return path


def plot_bars(path, groups: dict, ylabel: str, title: str):
    """Grouped bar plot: ``{series label: {category: value}}`` to a PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from mirefine.core.io import atomic_path

    labels = list(groups)
    cats = list(dict.fromkeys(c for g in groups.values() for c in g))       # in the order given
    fig = Figure(figsize=(max(6, 0.6 * len(cats) * max(1, len(labels)) / 2), 3.8), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / max(1, len(labels))
    x = np.arange(len(cats))
    for i, lab in enumerate(labels):
        ax.bar(x + (i - (len(labels) - 1) / 2) * width, [groups[lab].get(c, 0.0) for c in cats], width, label=lab)
    ax.set_xticks(x)
    long_labels = max((len(str(c)) for c in cats), default=0) > 6
    ax.set_xticklabels([str(c) for c in cats], rotation=30 if long_labels else 0, ha="right" if long_labels else "center")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)   # beside, never over a bar
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", bbox_inches="tight")
    return path
