"""Checks of what a figure shows, not how many bytes it takes (issue 16).

Two views of the same figure: the Figure object as the code built it
(panels, series, their data), caught as it is saved, and the PNG as written,
read back (share of pixels that are not background, pixels of a series' colour).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colors
from matplotlib import image as mpimg
from matplotlib.figure import Figure


@contextlib.contextmanager
def saved_figures() -> Iterator[dict[str, Figure]]:
    """Every Figure saved inside the block, by the file name it was saved to (it is still saved)."""
    caught: dict[str, Figure] = {}
    original = Figure.savefig

    def savefig(self: Figure, fname: Any, *args: Any, **kwargs: Any) -> None:
        caught[Path(fname).name] = self
        original(self, fname, *args, **kwargs)

    Figure.savefig = savefig  # type: ignore[method-assign]
    try:
        yield caught
    finally:
        Figure.savefig = original  # type: ignore[method-assign]


def read_png(path: Path) -> np.ndarray:
    """RGB in [0, 1], (rows, cols, 3)."""
    img = np.asarray(mpimg.imread(path), dtype=np.float64)
    assert img.ndim == 3 and img.shape[2] in (3, 4), img.shape
    return img[:, :, :3]


def ink_share(rgb: np.ndarray, background: str = "white") -> float:
    """Share of the pixels that differ from the background colour."""
    bg = np.asarray(colors.to_rgb(background))
    return float(np.mean(np.any(np.abs(rgb - bg) > 0.02, axis=2)))


def colour_share(rgb: np.ndarray, colour: str | tuple[float, float, float], tolerance: float = 0.06) -> float:
    """Share of the pixels within ``tolerance`` (per channel) of ``colour``."""
    c = np.asarray(colors.to_rgb(colour))
    return float(np.mean(np.all(np.abs(rgb - c) <= tolerance, axis=2)))


def visible_axes(fig: Figure) -> list[Any]:
    return [ax for ax in fig.axes if ax.get_visible()]


def data_lines(ax: Any) -> list[Any]:
    """The axes' Line2D series with at least two points (markers and axhline/axvline excluded)."""
    return [line for line in ax.get_lines() if len(np.atleast_1d(line.get_xdata())) >= 2
            and not _is_rule(line)]


def _is_rule(line: Any) -> bool:
    """An axhline/axvline: drawn in axes coordinates along one of its axes."""
    return bool(line.get_transform() != line.axes.transData)
