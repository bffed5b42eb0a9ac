"""Surface error maps: the :class:`SurfaceMap` type, metrics, form removal, resampling.

- :mod:`.map`: :class:`SurfaceMap` (heights in nm on a regular grid, NaN where
  invalid), :class:`Aperture`, :class:`SurfaceStats`.
- :mod:`.fit`: piston/tilt/power removal and Zernike fits (Noll or ANSI order).
- :mod:`.resampling`: NaN-aware resampling, cropping and dropout filling.
- :mod:`.io`: :func:`~mrfpos.surface.io.read_surface` and
  :func:`~mrfpos.surface.io.write_surface` (Zygo .dat/.datx, text, NumPy); imported
  on demand (it needs h5py).
- :mod:`.plot`: figures (matplotlib, imported on demand).
"""

from .fit import FormFit, ZernikeFit, fit_form, fit_zernike, remove_form
from .map import Aperture, SurfaceMap, SurfaceStats, convergence_ratio, parse_aperture
from .resampling import crop, fill_dropouts, resample, resample_to, sample

__all__ = [
    "Aperture",
    "FormFit",
    "SurfaceMap",
    "SurfaceStats",
    "ZernikeFit",
    "convergence_ratio",
    "crop",
    "fill_dropouts",
    "fit_form",
    "fit_zernike",
    "parse_aperture",
    "remove_form",
    "resample",
    "resample_to",
    "sample",
]
