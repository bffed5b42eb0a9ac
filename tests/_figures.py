"""The figures a plot function draws, kept for the tests to look at (the files are written
all the same), and their pixels as drawn."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from types import ModuleType
from typing import Any

import numpy as np

PNG = b"\x89PNG\r\n\x1a\n"


@contextlib.contextmanager
def kept_figures(monkeypatch: Any, module: ModuleType) -> Iterator[list[Any]]:
    """Every figure ``module`` saves through its ``save_figure``, in order; the file is
    still written by the real ``save_figure``."""
    figures: list[Any] = []
    real = module.save_figure

    def keep(fig: Any, path: Any, **options: Any) -> Any:
        figures.append(fig)
        return real(fig, path, **options)

    monkeypatch.setattr(module, "save_figure", keep)
    yield figures


def drawn(fig: Any) -> np.ndarray:
    """The figure drawn by Agg at its own dpi: (rows, columns, RGB) uint8, row 0 on top."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def pixel(image: np.ndarray, ax: Any, x: float, y: float, *, around: int = 0) -> np.ndarray:
    """The RGB pixels of the drawn ``image`` within ``around`` px of data point (x, y) of
    ``ax`` (after :func:`drawn`), as an (k, 3) array."""
    u, v = ax.transData.transform((x, y))
    r, c = image.shape[0] - 1 - round(float(v)), round(float(u))
    block = image[max(r - around, 0) : r + around + 1, max(c - around, 0) : c + around + 1]
    return block.reshape(-1, 3).astype(int)


def near(pixels: np.ndarray, rgb: tuple[int, int, int], tol: int = 40) -> bool:
    """Some pixel within ``tol`` of ``rgb`` in every channel."""
    return bool(np.any(np.all(np.abs(pixels - np.array(rgb)) <= tol, axis=1)))
