"""Figures of the polishing part: removal vs depth (Fig. 5), maps, η sweeps (Figs. 3–6)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from scipy import ndimage

from .._io import save_figure
from ..polishing.realization import SimulationResult
from ..polishing.removal import TABLE1_DEPTHS_MM, MRFRemoval, RemovalFunction
from ..polishing.sweeps import ETA_THRESHOLD, PAPER_ETA, ToleranceResult
from ..surface.plot import draw_map, map_title

__all__ = [
    "plot_dwell",
    "plot_maps",
    "plot_removal_vs_depth",
    "plot_tolerance",
]


def _figure(w: float, h: float) -> Figure:
    return Figure(figsize=(w, h), layout="constrained")


def plot_removal_vs_depth(
    removal: RemovalFunction,
    path: str | Path,
    *,
    depths_mm: Sequence[float] = TABLE1_DEPTHS_MM,
    pixel_mm: float = 0.05,
) -> Path:
    """Fig. 5: (a) removal profiles through the tool point along the flow at each
    depth; (b) volumetric rate (mm³/min) and spot length (mm) against depth."""
    lo, hi = removal.depth_range_mm
    depths = [d for d in depths_mm if lo - 1e-9 <= d <= hi + 1e-9] or [removal.nominal_depth_mm]
    fig = _figure(11, 4.2)
    ax1, ax2 = fig.subplots(1, 2)
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    vol, length = [], []
    flow = np.radians(getattr(removal, "flow_deg", 0.0))
    for i, d in enumerate(depths):
        k = removal.kernel(d, pixel_mm)
        ny, nx = k.shape
        s = (np.arange(max(nx, ny)) - max(nx, ny) // 2) * pixel_mm
        cols = nx // 2 + s * np.cos(flow) / pixel_mm
        rows = ny // 2 + s * np.sin(flow) / pixel_mm
        prof = ndimage.map_coordinates(k, [rows, cols], order=1, mode="constant")
        ax1.plot(s, prof, color=cmap(i / max(1, len(depths) - 1)), label=f"{d:g} mm")
        vol.append(k.sum() * pixel_mm**2 * 1e-6 * 60)
        if isinstance(removal, MRFRemoval):
            length.append(removal.length_mm(d))
        else:
            on = prof > 1e-3 * max(prof.max(), 1e-300)
            length.append((np.count_nonzero(on)) * pixel_mm)
    ax1.set_xlabel("position along the flow (mm), tool point at 0")
    ax1.set_ylabel("removal rate (nm/s)")
    ax1.set_title("(a) removal profiles at the Table 1 depths")
    ax1.legend(fontsize=7, ncol=2)
    ax1.grid(alpha=0.3)
    ax2.plot(depths, vol, "o-", color="C0")
    ax2.set_xlabel("indentation depth (mm)")
    ax2.set_ylabel("volumetric removal rate (mm³/min)", color="C0")
    ax3 = ax2.twinx()
    ax3.plot(depths, length, "s--", color="C3")
    ax3.set_ylabel("spot length (mm)", color="C3")
    ax2.set_title("(b) volume rate and length against depth")
    ax2.grid(alpha=0.3)
    fig.suptitle(removal.describe(), fontsize=8)
    return save_figure(fig, path)


def plot_maps(result: SimulationResult, path: str | Path) -> Path:
    """Initial error, ideal residual and residual with the positioning error (Figs. 3, 4, 6).

    The two residuals share one colour scale (that of the actual residual).
    """
    fig = _figure(15, 4.6)
    axes = fig.subplots(1, 3)
    ca = result.clear_aperture_mm
    pose = ", ".join(f"{v:g}" for v in result.pose)
    extra = f", normal {1e3 * result.normal_offset_mm:g} µm" if result.normal_offset_mm else ""
    res = result.residual
    v = res.height_nm[res.valid]
    half = float(np.max(np.abs(v - v.mean()))) or 1.0
    panels = (
        (result.initial, "initial error", None, None),
        (result.ideal_residual, "ideal residual", (v.mean() - half, v.mean() + half), None),
        (res, f"residual, g = [{pose}]{extra}", (v.mean() - half, v.mean() + half), None),
    )
    for ax, (m, title, vlim, _) in zip(axes, panels, strict=True):
        im = draw_map(ax, m, aperture_mm=ca, vlim_nm=vlim)
        fig.colorbar(im, ax=ax, label="height (nm)", shrink=0.85)
        ax.set_title(map_title(m, title, ca), fontsize=9)
    fig.suptitle(f"{result.workpiece}: η = {100 * result.eta:.1f} % ({ca:g} mm clear aperture)")
    return save_figure(fig, path)


def plot_dwell(result: SimulationResult, path: str | Path) -> Path:
    """Dwell map (s) and indentation depth per dwell point (µm)."""
    d = result.dwell
    fig = _figure(10.5, 4.4)
    ax1, ax2 = fig.subplots(1, 2)
    h = 0.5 * d.spacing_mm
    ext = [d.x_mm[0] - h, d.x_mm[-1] + h, d.y_mm[0] - h, d.y_mm[-1] + h]
    im = ax1.imshow(
        np.where(d.dwell_s > 0, d.dwell_s, np.nan), origin="lower", extent=ext, cmap="viridis"
    )
    fig.colorbar(im, ax=ax1, label="dwell (s)", shrink=0.85)
    ax1.set_title(f"dwell map: total {d.total_s / 60:.1f} min", fontsize=9)
    im2 = ax2.imshow(result.depth_mm * 1e3, origin="lower", extent=ext, cmap="magma")
    fig.colorbar(im2, ax=ax2, label="indentation depth (µm)", shrink=0.85)
    lo, hi = result.depth_range_mm
    ax2.set_title(f"indentation depth {1e3 * lo:.1f}–{1e3 * hi:.1f} µm", fontsize=9)
    for ax in (ax1, ax2):
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_aspect("equal")
    return save_figure(fig, path)


_PAPER_POINTS = {
    "x": (0.4, PAPER_ETA["x_0.4mm"]),
    "c": (10.0, PAPER_ETA["c_10deg"]),
    "normal": (0.02, PAPER_ETA["normal_0.02mm"]),
}


def plot_tolerance(result: ToleranceResult, path: str | Path, *, paper: bool = True) -> Path:
    """η against each DOF's error with the 80 % line and thresholds (Figs. 3c, 4f, 6c)."""
    names = list(result.dofs)
    n = len(names)
    cols = min(3, max(1, n))
    rows = int(np.ceil(n / cols))
    fig = _figure(4.6 * cols, 3.6 * rows)
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax, name in zip(axes.ravel(), names, strict=False):
        sw = result.dofs[name]
        order = np.argsort(sw.errors)
        scale = 1e3 if sw.unit == "mm" and np.max(np.abs(sw.errors)) < 1 else 1.0
        unit = "µm" if scale == 1e3 else sw.unit
        # η = 1 at zero error by definition: the curve (and the threshold) pass through it
        e = np.concatenate([sw.errors[order], [0.0]])
        h = np.concatenate([sw.eta[order], [1.0]])
        o2 = np.argsort(e, kind="stable")
        ax.plot(e[o2] * scale, h[o2] * 100, "-", color="C0")
        ax.plot(sw.errors * scale, sw.eta * 100, "o", ms=4, color="C0")
        ax.plot([0.0], [100.0], "o", ms=5, mfc="white", color="C0")
        ax.axhline(100 * ETA_THRESHOLD, color="k", lw=0.8, ls=":")
        label = "threshold: none"
        if sw.threshold is not None:
            label = f"threshold {sw.threshold * scale:.3g} {unit}"
            for t in (sw.threshold_positive, sw.threshold_negative):
                if t is not None:
                    sign = -1 if t == sw.threshold_negative and t != sw.threshold_positive else 1
                    ax.axvline(sign * t * scale, color="C3", lw=0.8, ls="--")
            if sw.threshold_positive is None and sw.threshold_negative is None:
                ax.axvline(sw.threshold * scale, color="C3", lw=0.8, ls="--")
        if paper and name in _PAPER_POINTS and result.workpiece == "flat":
            e, h = _PAPER_POINTS[name]
            ax.plot([e * scale], [100 * h], "r*", ms=10, label="paper")
        ax.set_title(f"{name.upper() if name != 'normal' else 'normal'}: {label}", fontsize=9)
        ax.set_xlabel(f"error ({unit})")
        ax.set_ylabel("η (%)")
        ax.set_ylim(0, 105)
        ax.grid(alpha=0.3)
        if paper and name in _PAPER_POINTS and result.workpiece == "flat":
            ax.legend(fontsize=7)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    ideal = result.ideal
    fig.suptitle(
        f"{result.workpiece}: RMS {ideal['rms_before_nm']:.3g} → {ideal['rms_after_nm']:.3g} nm "
        f"ideal; combined Table 2 error η = {100 * result.combined_eta:.1f} %"
    )
    return save_figure(fig, path)
