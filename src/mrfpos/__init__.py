"""mrfpos: workpiece self-positioning for magnetorheological finishing.

The stable names of the project's contract are importable from here:

- :func:`load_workpiece`, :func:`pose_matrix`, :func:`pose_vector`, :func:`normal_error`
  (geometry),
- :func:`read_surface` (surface maps),
- :func:`locate` (probe and vision localization).

Subpackages: ``geometry`` (poses, surfaces, normal error), ``surface`` (maps, file
formats, metrics), ``polishing`` (removal functions, dwell time, simulation,
tolerance), ``vision``, ``probe``, ``machine`` (virtual machine, programs, offsets),
``report`` and ``cli``.
"""

from __future__ import annotations

import importlib
from typing import Any

from ._version import __version__
from .errors import InputError
from .geometry.contour import normal_error
from .geometry.pose import pose_matrix, pose_vector
from .geometry.workpiece import Workpiece, load_workpiece

# Names whose home subpackages import heavier dependencies are loaded on first use.
_LAZY = {
    "read_surface": "mrfpos.surface.io",
    "write_surface": "mrfpos.surface.io",
    "SurfaceMap": "mrfpos.surface.map",
    "locate": "mrfpos.probe.localize",
}

__all__ = [
    "InputError",
    "Workpiece",
    "__version__",
    "load_workpiece",
    "normal_error",
    "pose_matrix",
    "pose_vector",
    *_LAZY,
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'mrfpos' has no attribute {name!r}")
