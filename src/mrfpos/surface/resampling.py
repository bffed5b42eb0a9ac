"""Resampling, cropping and filling of surface maps, without inventing data.

Rules
-----
- Interpolation is bilinear and NaN-aware: a value is returned only where every
  source point that carries weight is valid, so no NaN bleeds into valid points and
  no point outside the data becomes valid. Outside the source grid the result is NaN.
- Coarsening (a new spacing over 1.5 × the old) first averages each point with its
  valid neighbours over the new pixel (a normalised box filter, kept only at points
  that were valid) to avoid aliasing.
- Only :func:`fill_dropouts` creates values where there were none, and only when asked:
  ``method="laplace"`` solves the discrete Laplace equation with the valid points as
  boundary values (smooth; exact for harmonic forms such as tilt and astigmatism);
  ``method="gerchberg"`` starts there and alternates a low-pass filter with
  re-imposing the measured points (band-limited extension, as used before dwell-time
  deconvolution; Opt. Express 29:15114, 2021).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import scipy.ndimage
import scipy.sparse
import scipy.sparse.linalg
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
from .map import ApertureLike, SurfaceMap

__all__ = ["crop", "fill_dropouts", "resample", "resample_to", "sample"]

Array = NDArray[np.float64]
_EPS = 1e-9


def _axis_weights(t: Array, n: int) -> tuple[NDArray[np.intp], Array, NDArray[np.bool_]]:
    """Lower index, fractional weight and in-range flag of fractional indices ``t``."""
    snap = np.rint(t)
    t = np.where(np.abs(t - snap) <= _EPS, snap, t)  # exactly on grid lines
    inside = (t >= -_EPS) & (t <= (n - 1) + _EPS)
    if n == 1:
        return np.zeros(t.shape, dtype=np.intp), np.zeros(t.shape), inside & (np.abs(t) <= _EPS)
    tc = np.clip(t, 0, n - 1)
    i0 = np.minimum(np.floor(tc).astype(np.intp), n - 2)
    return i0, tc - i0, inside


def sample(surface: SurfaceMap, x_mm: ArrayLike, y_mm: ArrayLike) -> Array:
    """Bilinear heights (nm) at workpiece points (x, y), mm; NaN where not all data.

    A point gets a value only if each grid point with non-zero weight is valid; points
    exactly on a grid point need only that point.
    """
    xa, ya = np.broadcast_arrays(np.asarray(x_mm, dtype=float), np.asarray(y_mm, dtype=float))
    ny, nx = surface.shape
    fx = (xa.ravel() - surface.x_mm[0]) / surface.dx_mm
    fy = (ya.ravel() - surface.y_mm[0]) / surface.dy_mm  # type: ignore[operator]
    i0, wx, okx = _axis_weights(fx, nx)
    j0, wy, oky = _axis_weights(fy, ny)
    i1 = np.minimum(i0 + 1, nx - 1)
    j1 = np.minimum(j0 + 1, ny - 1)
    h = surface.height_nm
    bad = np.isnan(h)
    h0 = np.where(bad, 0.0, h)
    out = np.zeros(fx.size)
    blocked = np.zeros(fx.size, dtype=bool)
    for jj, wj in ((j0, 1 - wy), (j1, wy)):
        for ii, wi in ((i0, 1 - wx), (i1, wx)):
            w = wj * wi
            out += w * h0[jj, ii]
            blocked |= (w > _EPS) & bad[jj, ii]
    out[blocked | ~okx | ~oky] = np.nan
    return out.reshape(xa.shape)


def _antialias(surface: SurfaceMap, fx: float, fy: float) -> SurfaceMap:
    """Normalised box average over about (fx × fy) source pixels, kept at valid points."""
    # odd widths keep the filter centred on each point
    kx, ky = 2 * int(fx // 2) + 1, 2 * int(fy // 2) + 1
    if kx == 1 and ky == 1:
        return surface
    valid = surface.valid
    h0 = np.where(valid, surface.height_nm, 0.0)
    num = scipy.ndimage.uniform_filter(h0, size=(ky, kx), mode="constant")
    den = scipy.ndimage.uniform_filter(valid.astype(float), size=(ky, kx), mode="constant")
    with np.errstate(invalid="ignore", divide="ignore"):
        avg = num / den
    return surface.with_heights(np.where(valid & (den > 0), avg, np.nan))


def resample_to(surface: SurfaceMap, target: SurfaceMap, *, antialias: bool = True) -> SurfaceMap:
    """``surface`` on the grid of ``target`` (same frame; ``target``'s heights unused).

    Returns a map with ``target``'s pixel size and origin and ``surface``'s other
    fields; NaN where ``surface`` has no data to interpolate from.
    """
    src = surface
    if antialias:
        fx, fy = target.dx_mm / surface.dx_mm, target.dy_mm / surface.dy_mm  # type: ignore[operator]
        if fx > 1.5 or fy > 1.5:
            src = _antialias(surface, fx, fy)
    X, Y = target.grid()
    h = sample(src, X, Y)
    return SurfaceMap(
        h,
        dx_mm=target.dx_mm,
        dy_mm=target.dy_mm,
        origin_mm=target.origin_mm,
        wavelength_nm=surface.wavelength_nm,
        source=surface.source,
        meta=dict(surface.meta),
    )


def resample(
    surface: SurfaceMap, *, dx_mm: float, dy_mm: float | None = None, antialias: bool = True
) -> SurfaceMap:
    """``surface`` on a new regular grid of spacing ``dx_mm`` (``dy_mm``), mm.

    The new grid has the same centre and covers the old grid's span (as many whole
    new pixels as fit).
    """
    dy_mm = dx_mm if dy_mm is None else dy_mm
    for key, v in (("dx_mm", dx_mm), ("dy_mm", dy_mm)):
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"resample: {key} must be a positive spacing, got {v}")
    x, y = surface.x_mm, surface.y_mm
    nx = int(np.floor((x[-1] - x[0]) / dx_mm + 1e-9)) + 1
    ny = int(np.floor((y[-1] - y[0]) / dy_mm + 1e-9)) + 1
    if nx * ny > 100_000_000:
        raise InputError(f"resample: a {ny} × {nx} grid is too large")
    cx, cy = 0.5 * (x[0] + x[-1]), 0.5 * (y[0] + y[-1])
    target = SurfaceMap(
        np.zeros((ny, nx)),
        dx_mm=dx_mm,
        dy_mm=dy_mm,
        origin_mm=(cx - 0.5 * (nx - 1) * dx_mm, cy - 0.5 * (ny - 1) * dy_mm),
    )
    return resample_to(surface, target, antialias=antialias)


def crop(
    surface: SurfaceMap,
    aperture_mm: ApertureLike,
    *,
    center_mm: tuple[float, float] = (0.0, 0.0),
    trim: bool = True,
) -> SurfaceMap:
    """NaN outside the aperture and (``trim``) the grid cut to the remaining data."""
    out = surface.masked(aperture_mm, center_mm)
    if out.n_valid == 0:
        raise InputError(f"{surface.source or 'surface map'}: no valid points in the aperture")
    return out.trimmed() if trim else out


def _laplace_fill(h: Array, unknown: NDArray[np.bool_], usable: NDArray[np.bool_]) -> Array:
    """Fill ``unknown`` points by the discrete Laplace equation.

    ``usable`` marks the points that may be neighbours (known or unknown); the others
    act as insulating (Neumann) boundaries. Unknown regions touching no known point get
    the mean of the known points.
    """
    known = usable & ~unknown
    out = h.copy()
    labels, n_comp = scipy.ndimage.label(unknown)
    if n_comp == 0:
        return out
    touches = scipy.ndimage.binary_dilation(known) & unknown
    reached = np.unique(labels[touches])
    reached = reached[reached > 0]
    lonely = unknown & ~np.isin(labels, reached)
    if lonely.any():
        out[lonely] = float(np.mean(h[known]))
    solve = unknown & ~lonely
    n = int(solve.sum())
    if n == 0:
        return out
    ny, nx = h.shape
    index = np.full(h.shape, -1, dtype=np.int64)
    index[solve] = np.arange(n)
    rows, cols, vals = [], [], []
    diag = np.zeros(n)
    rhs = np.zeros(n)
    jj, ii = np.nonzero(solve)
    me = index[jj, ii]
    h0 = np.where(known, h, 0.0)
    for dj, di in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        qj, qi = jj + dj, ii + di
        inside = (qj >= 0) & (qj < ny) & (qi >= 0) & (qi < nx)
        qj_c, qi_c = np.clip(qj, 0, ny - 1), np.clip(qi, 0, nx - 1)
        use = inside & usable[qj_c, qi_c]
        diag += use
        is_known = use & known[qj_c, qi_c]
        rhs += np.where(is_known, h0[qj_c, qi_c], 0.0)
        is_unknown = use & solve[qj_c, qi_c]
        rows.append(me[is_unknown])
        cols.append(index[qj_c[is_unknown], qi_c[is_unknown]])
        vals.append(-np.ones(int(is_unknown.sum())))
    A = scipy.sparse.csr_matrix(
        (
            np.concatenate([diag, *vals]),
            (np.concatenate([np.arange(n), *rows]), np.concatenate([np.arange(n), *cols])),
        ),
        shape=(n, n),
    )
    out[solve] = scipy.sparse.linalg.spsolve(A.tocsc(), rhs)
    return out


def _gerchberg(
    h: Array, known: NDArray[np.bool_], fill: NDArray[np.bool_], iterations: int, cutoff: float
) -> Array:
    """Alternate a circular low-pass (cycles/pixel) with re-imposing the known points."""
    ny, nx = h.shape
    py, px = ny // 2, nx // 2
    fy = np.fft.fftfreq(ny + 2 * py)[:, None]
    fx = np.fft.rfftfreq(nx + 2 * px)[None, :]
    keep = np.hypot(fx, fy) <= cutoff
    u = h.copy()
    for _ in range(iterations):
        padded = np.pad(u, ((py, py), (px, px)), mode="reflect" if min(ny, nx) > 1 else "edge")
        low = np.fft.irfft2(np.fft.rfft2(padded) * keep, s=padded.shape)[py : py + ny, px : px + nx]
        u = np.where(fill, low, u)
    return u


def fill_dropouts(
    surface: SurfaceMap,
    *,
    method: Literal["laplace", "gerchberg"] = "laplace",
    aperture_mm: ApertureLike = None,
    center_mm: tuple[float, float] = (0.0, 0.0),
    iterations: int = 100,
    cutoff_cycles_per_pixel: float = 0.05,
) -> SurfaceMap:
    """Fill the invalid points inside an aperture (the whole grid if None).

    Parameters
    ----------
    surface : SurfaceMap
    method : {"laplace", "gerchberg"}
        Smooth harmonic fill, or band-limited Gerchberg extension started from it.
    aperture_mm : float, Aperture or None
        Where to fill; points outside keep their values (and NaN). With None every
        point of the grid becomes valid (extension to the full grid).
    center_mm : (float, float)
        Centre of a numeric ``aperture_mm``.
    iterations, cutoff_cycles_per_pixel
        Gerchberg only: number of iterations and low-pass radius (cycles per pixel).

    Returns
    -------
    SurfaceMap
        Same grid; measured points unchanged.
    """
    if surface.n_valid == 0:
        raise InputError(f"{surface.source or 'surface map'}: nothing to fill from")
    ap = SurfaceMap._aperture(aperture_mm, center_mm)
    if ap is None:
        region = np.ones(surface.shape, dtype=bool)
    else:
        X, Y = surface.grid()
        region = ap.contains(X, Y)
    known = surface.valid
    unknown = region & ~known
    usable = region | known
    h = _laplace_fill(surface.height_nm, unknown, usable)
    if method == "gerchberg":
        if not (0 < cutoff_cycles_per_pixel <= 0.5):
            raise InputError(
                f"cutoff_cycles_per_pixel must be in (0, 0.5], got {cutoff_cycles_per_pixel}"
            )
        work = np.where(usable, h, float(np.mean(surface.height_nm[known])))
        g = _gerchberg(work, known, unknown, int(iterations), cutoff_cycles_per_pixel)
        h = np.where(unknown, g, h)
    elif method != "laplace":
        raise InputError(f"method: expected 'laplace' or 'gerchberg', got {method!r}")
    return surface.with_heights(h, meta={**surface.meta, "filled": int(unknown.sum())})
