"""Figures of the geometry part: normal-error maps and the Fig. 7e/f sweep.

Figures are built with ``matplotlib.figure.Figure`` (no pyplot, no backend switch),
saved atomically; the format follows the file's suffix (PNG, SVG, PDF).
"""

from __future__ import annotations

from pathlib import Path

from matplotlib.figure import Figure

from .._io import save_figure
from ..geometry.contour import PAPER_COMBINED_UM, NormalErrorResult, NormalErrorSweep


def map_extent(x_mm, y_mm) -> list[float]:  # type: ignore[no-untyped-def]
    """imshow extent of pixel-centred coordinates: the half-pixel pad on each side."""
    dx = (x_mm[-1] - x_mm[0]) / max(len(x_mm) - 1, 1)
    dy = (y_mm[-1] - y_mm[0]) / max(len(y_mm) - 1, 1)
    return [x_mm[0] - dx / 2, x_mm[-1] + dx / 2, y_mm[0] - dy / 2, y_mm[-1] + dy / 2]


def plot_normal_error(result: NormalErrorResult, path: str | Path) -> Path:
    """Map of the signed normal error (µm) over the aperture, as in Fig. 7a–d."""
    fig = Figure(figsize=(5.2, 4.4))
    ax = fig.add_subplot()
    lim = max(float(abs(result.max_abs_um)), 1e-12)
    im = ax.imshow(
        result.map_um,
        origin="lower",
        extent=map_extent(result.x_mm, result.y_mm),
        cmap="RdBu_r",
        vmin=-lim,
        vmax=lim,
    )
    fig.colorbar(im, ax=ax, label="normal error (µm, + = deeper)")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    pose = ", ".join(f"{v:g}" for v in result.pose)
    ax.set_title(f"{result.workpiece}: g = [{pose}]\nmax |n| {result.max_abs_um:.3g} µm")
    return save_figure(fig, path)


def plot_normal_error_sweep(sweep: NormalErrorSweep, path: str | Path) -> Path:
    """Max |normal error| against each DOF's error, as in Fig. 7e (X, Z) and 7f (A, B)."""
    fig = Figure(figsize=(10, 4))
    ax1, ax2 = fig.subplots(1, 2)
    for dof, ax in (("x", ax1), ("y", ax1), ("z", ax1), ("a", ax2), ("b", ax2)):
        if dof in sweep.magnitudes:
            ax.plot(sweep.magnitudes[dof], sweep.max_abs_um[dof], "o-", label=dof.upper())
    ax1.set_xlabel("positioning error (mm)")
    ax2.set_xlabel("positioning error (deg)")
    for ax in (ax1, ax2):
        ax.set_ylabel("max normal contour error (µm)")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle(
        f"{sweep.workpiece}: combined error gives {sweep.combined_max_abs_um:.2f} µm "
        f"(paper {PAPER_COMBINED_UM} µm)"
    )
    return save_figure(fig, path)
