"""Matplotlib without pyplot (Agg canvas, no global state) and one colour per method."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # never a window: reports are built on headless machines

from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

FIXED_COLOURS = {"gt": "black", "zero": "tab:gray", "avg": "tab:brown"}
PALETTE = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:pink", "tab:olive", "tab:cyan"]
DPI = 110


def new_figure(width: float, height: float, layout: str | None = "constrained") -> Figure:
    fig = Figure(figsize=(width, height), dpi=DPI, layout=layout)
    FigureCanvasAgg(fig)
    return fig


def colour(method: str, methods: list[str] | tuple[str, ...]) -> str:
    """A baseline's fixed colour, else the method's place in the sweep's method list."""
    if method in FIXED_COLOURS:
        return FIXED_COLOURS[method]
    index = list(methods).index(method) if method in methods else len(methods)
    return PALETTE[index % len(PALETTE)]


def save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    return path


def figure_rgb(fig: Figure):
    """(H, W, 3) uint8 pixels of a drawn figure (a frame of a clip)."""
    import numpy as np

    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
