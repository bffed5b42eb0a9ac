"""Grids, FFT convolution with cached kernel spectra, resampling and surface extension.

Internal helpers of the polishing part (maps are resampled with
:mod:`mrfpos.surface.resampling`). The simulation grid is square, centred on
the workpiece origin with a node at (0, 0); dwell points sit on every ``stride``-th
node, so a dwell field is turned into a field on the simulation grid by zero
insertion (:meth:`SimGrid.upsample`) and back by sampling (:meth:`SimGrid.sample`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import fft as sfft
from scipy import ndimage

from .._limits import check_grid
from ..errors import InputError

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SimGrid:
    """A square simulation grid ``(−n … n)·dx_mm`` on both axes, dwell every ``stride``.

    Attributes
    ----------
    dx_mm : float
        Pixel size, mm.
    n : int
        Half-size in pixels (the grid has 2n + 1 nodes a side); a multiple of ``stride``.
    stride : int
        Dwell points sit on every ``stride``-th node, including (0, 0).
    """

    dx_mm: float
    n: int
    stride: int = 1

    @classmethod
    def covering(cls, half_width_mm: float, dx_mm: float, stride: int = 1) -> SimGrid:
        """The smallest grid whose half-width is at least ``half_width_mm``."""
        n = math.ceil(half_width_mm / (dx_mm * stride) - 1e-9) * stride
        check_grid((2 * n + 1, 2 * n + 1), f"simulation grid of {dx_mm:g} mm")
        return cls(float(dx_mm), int(n), int(stride))

    @property
    def size(self) -> int:
        return 2 * self.n + 1

    @property
    def shape(self) -> tuple[int, int]:
        return (self.size, self.size)

    @property
    def x_mm(self) -> Array:
        return np.arange(-self.n, self.n + 1) * self.dx_mm

    @property
    def y_mm(self) -> Array:
        return self.x_mm

    @property
    def spacing_mm(self) -> float:
        """Dwell-point spacing, mm."""
        return self.dx_mm * self.stride

    @property
    def dwell_x_mm(self) -> Array:
        return self.x_mm[:: self.stride]

    @property
    def dwell_shape(self) -> tuple[int, int]:
        m = 2 * (self.n // self.stride) + 1
        return (m, m)

    def grid(self) -> tuple[Array, Array]:
        return np.meshgrid(self.x_mm, self.y_mm)

    def dwell_grid(self) -> tuple[Array, Array]:
        return np.meshgrid(self.dwell_x_mm, self.dwell_x_mm)

    def upsample(self, t: Array) -> Array:
        """Dwell field (dwell grid) to an impulse field on the simulation grid."""
        if self.stride == 1:
            return t
        out = np.zeros(self.shape, dtype=t.dtype)
        out[:: self.stride, :: self.stride] = t
        return out

    def sample(self, f: Array) -> Array:
        """Simulation-grid field at the dwell points (the adjoint of :meth:`upsample`)."""
        return f if self.stride == 1 else f[:: self.stride, :: self.stride]


class Convolver:
    """Linear ('same'-aligned) convolution on a fixed grid with cached kernel spectra.

    ``convolve(f, K)[p] = Σ_q f[q] K[p − q + c]`` with c the kernel centre, the
    alignment of ``scipy.signal.fftconvolve(f, K, mode="same")`` for odd kernels.
    Zero padding to at least ``shape + kernel_shape − 1`` avoids wrap-around.
    Fields and spectra keep their precision: float32 fields with a complex64
    spectrum (``spectrum(K, single=True)``) are transformed in single precision.
    """

    def __init__(self, shape: tuple[int, int], kernel_shape: tuple[int, int], workers: int = 1):
        ky, kx = kernel_shape
        if ky % 2 == 0 or kx % 2 == 0:
            raise ValueError("kernel shape must be odd")
        self.shape = shape
        self.kernel_shape = kernel_shape
        self.center = (ky // 2, kx // 2)
        self.fshape = (
            sfft.next_fast_len(shape[0] + ky - 1, real=True),
            sfft.next_fast_len(shape[1] + kx - 1, real=True),
        )
        self.workers = workers

    def spectrum(self, kernel: Array, *, single: bool = False) -> NDArray[np.complexfloating]:
        """Spectrum of an odd kernel no larger than ``kernel_shape`` (centred in it)."""
        ky, kx = kernel.shape
        oy = self.center[0] - ky // 2
        ox = self.center[1] - kx // 2
        if oy < 0 or ox < 0:
            raise ValueError("kernel larger than the convolver's kernel shape")
        pad = np.zeros(self.kernel_shape, dtype=np.float32 if single else np.float64)
        pad[oy : oy + ky, ox : ox + kx] = kernel
        return sfft.rfft2(pad, s=self.fshape, workers=self.workers)

    def forward(self, field: Array) -> NDArray[np.complex128]:
        return sfft.rfft2(field, s=self.fshape, workers=self.workers)

    def inverse(self, spec: NDArray[np.complex128]) -> Array:
        """Back to the grid ('same' crop) from a product of spectra."""
        full = sfft.irfft2(spec, s=self.fshape, workers=self.workers)
        cy, cx = self.center
        return full[cy : cy + self.shape[0], cx : cx + self.shape[1]]

    def convolve(self, field: Array, kspec: NDArray[np.complex128]) -> Array:
        return self.inverse(self.forward(field) * kspec)

    def correlate(self, field: Array, kspec: NDArray[np.complex128]) -> Array:
        """Adjoint of :meth:`convolve` (for gradients)."""
        cy, cx = self.center
        pad = np.zeros(self.fshape, dtype=field.dtype)
        pad[cy : cy + self.shape[0], cx : cx + self.shape[1]] = field
        full = sfft.irfft2(
            sfft.rfft2(pad, workers=self.workers) * np.conj(kspec),
            s=self.fshape,
            workers=self.workers,
        )
        return full[: self.shape[0], : self.shape[1]]


def extend_nearest(values: Array, valid: NDArray[np.bool_]) -> Array:
    """Fill invalid points with the value of the nearest valid point (surface extension)."""
    if not valid.any():
        raise InputError("surface map: no valid points to extend")
    if valid.all():
        return values.copy()
    idx = ndimage.distance_transform_edt(~valid, return_distances=False, return_indices=True)
    return values[tuple(idx)]


def extend_smooth(values: Array, valid: NDArray[np.bool_], sigma_px: float) -> Array:
    """Nearest-neighbour extension blended smoothly outward (NaN-aware Gaussian average)."""
    near = extend_nearest(values, valid)
    if sigma_px <= 0:
        return near
    w = valid.astype(float)
    num = ndimage.gaussian_filter(np.where(valid, values, 0.0), sigma_px, mode="nearest")
    den = ndimage.gaussian_filter(w, sigma_px, mode="nearest")
    with np.errstate(invalid="ignore", divide="ignore"):
        smooth = np.where(den > 1e-3, num / np.maximum(den, 1e-300), near)
    return np.where(valid, values, smooth)
