"""Geometry: poses (paper eqs. 2, 28), surfaces, workpieces and the normal contour
error model (§2.3, eqs. 8–16). Imports nothing else of mrfpos but :mod:`mrfpos.errors`."""

from .contour import (
    TABLE2_COMBINED,
    TABLE2_MAGNITUDES,
    NormalErrorResult,
    NormalErrorSweep,
    aperture_grid,
    normal_error,
    normal_error_at,
    normal_error_sweep,
)
from .pose import (
    DOF_NAMES,
    DOF_UNITS,
    apply_pose,
    apply_pose_inverse,
    compose,
    invert,
    parse_pose,
    pose_matrix,
    pose_vector,
    residual_error,
    rotation_angles,
    rotation_matrix,
)
from .surfaces import IntersectionResult, Surface
from .workpiece import SHIPPED_WORKPIECES, Workpiece, load_workpiece, parse_workpiece

__all__ = [
    "DOF_NAMES",
    "DOF_UNITS",
    "SHIPPED_WORKPIECES",
    "TABLE2_COMBINED",
    "TABLE2_MAGNITUDES",
    "IntersectionResult",
    "NormalErrorResult",
    "NormalErrorSweep",
    "Surface",
    "Workpiece",
    "aperture_grid",
    "apply_pose",
    "apply_pose_inverse",
    "compose",
    "invert",
    "load_workpiece",
    "normal_error",
    "normal_error_at",
    "normal_error_sweep",
    "parse_pose",
    "parse_workpiece",
    "pose_matrix",
    "pose_vector",
    "residual_error",
    "rotation_angles",
    "rotation_matrix",
]
