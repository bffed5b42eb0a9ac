"""Normal contour error (paper §2.3, eqs. 8–16).

For a nominal tool point P1 on the ideal surface and tool axis u, the actual tool
point P2 is where the line P1 + t·u meets the displaced surface T(S). Following
eq. 14 the line is carried into the workpiece frame by T⁻¹, intersected with S, and
carried back (eq. 15); since T is rigid the parameter t of the intersection is the
same in both frames, so for a unit u the signed error is simply n = t.

Sign (docs/conventions.md): n > 0 when the displaced surface lies closer to the tool than
nominal, i.e. a deeper indentation. The tool sits on the +u side (u is the outward
normal or +z), so that is t > 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._limits import COUNTS
from ..errors import InputError
from .pose import DOF_NAMES, _rows_times, apply_pose_inverse, pose_matrix
from .surfaces import Surface
from .workpiece import Workpiece, load_workpiece

__all__ = [
    "PAPER_COMBINED_UM",
    "PAPER_FIG7",
    "TABLE2_COMBINED",
    "TABLE2_MAGNITUDES",
    "NormalErrorResult",
    "NormalErrorSweep",
    "aperture_grid",
    "normal_error",
    "normal_error_at",
    "normal_error_sweep",
]

ToolAxis = Literal["normal", "z"]
Array = NDArray[np.float64]


def aperture_grid(diameter_mm: float, spacing_mm: float) -> Array:
    """Grid coordinates −a/2 … a/2 with the given spacing, symmetric about 0, mm.

    The grid holds 0 and reaches the aperture edge when the spacing divides it.
    """
    if not np.isfinite(spacing_mm) or spacing_mm <= 0:
        raise InputError(f"grid: spacing must be positive, got {spacing_mm}")
    half = 0.5 * float(diameter_mm) / float(spacing_mm)
    top = COUNTS["normal_error_points"].high
    if not (2 * half + 1) ** 2 <= top:  # also refuses an overflow to inf
        raise InputError(
            f"grid: spacing {spacing_mm:g} mm over {diameter_mm:g} mm gives more than the "
            f"{top} points a normal-error grid may hold"
        )
    half = int(np.floor(half + 1e-9))
    return np.arange(-half, half + 1) * spacing_mm


def normal_error_at(
    surface: Surface,
    g: ArrayLike,
    x: ArrayLike,
    y: ArrayLike,
    *,
    tool_axis: ToolAxis = "normal",
) -> Array:
    """Signed normal contour error at nominal tool points (x, y), mm.

    Parameters
    ----------
    surface : Surface
        The ideal surface in the workpiece frame.
    g : array_like, shape (6,)
        Positioning error [x, y, z, a, b, c] (mm, deg): the part sits at G(g)
        instead of at the identity.
    x, y : array_like
        Workpiece-frame coordinates of the nominal tool points P1, mm.
    tool_axis : {"normal", "z"}
        ``"normal"``: u is the ideal outward normal at P1 (five-axis MRF);
        ``"z"``: u = +z (three-axis work).

    Returns
    -------
    ndarray
        n = ±|P1P2|, mm; positive for a deeper indentation; NaN where the tool
        axis misses the displaced surface.
    """
    T = pose_matrix(g)
    x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    p1 = surface.points(x, y)
    if tool_axis == "normal":
        u = surface.normal(x, y)
    elif tool_axis == "z":
        u = np.zeros_like(p1)
        u[..., 2] = 1.0
    else:
        raise InputError(f"tool_axis: expected 'normal' or 'z', got {tool_axis!r}")
    # Eq. 14: carry the line into the frame of the displaced surface.
    p0w = apply_pose_inverse(T, p1)
    uw = _rows_times(u, T[:3, :3])
    return surface.intersect(p0w, uw).t


@dataclass(frozen=True)
class NormalErrorResult:
    """Normal contour error map over the clear aperture.

    Attributes
    ----------
    x_mm, y_mm : (nx,), (ny,) ndarray
        Grid coordinates in the workpiece frame, mm.
    map_um : (ny, nx) ndarray
        Signed normal error, µm (row j is y_mm[j]); NaN outside the clear aperture
        and where the tool axis misses the displaced surface.
    pose : (6,) ndarray
        The positioning error, mm and deg.
    tool_axis : str
    max_abs_um : float
        Largest |n| inside the aperture, µm.
    rms_um : float
        Root mean square of n inside the aperture (about zero, not the mean), µm.
    mean_um, pv_um : float
        Mean and peak-to-valley of n, µm.
    max_at_mm : (float, float)
        Workpiece-frame (x, y) of the largest |n|, mm.
    n_missed : int
        Grid points inside the aperture where the tool axis missed the surface.
    """

    x_mm: Array
    y_mm: Array
    map_um: Array
    pose: Array
    tool_axis: str
    max_abs_um: float
    rms_um: float
    mean_um: float
    pv_um: float
    max_at_mm: tuple[float, float]
    n_missed: int = 0
    workpiece: str = field(default="")

    def summary(self) -> dict[str, object]:
        """The scalar results as a JSON-ready dictionary."""
        return {
            "workpiece": self.workpiece,
            "pose": [float(v) for v in self.pose],
            "tool_axis": self.tool_axis,
            "grid_mm": float(self.x_mm[1] - self.x_mm[0]) if self.x_mm.size > 1 else None,
            "shape": list(self.map_um.shape),
            "max_abs_um": self.max_abs_um,
            "rms_um": self.rms_um,
            "mean_um": self.mean_um,
            "pv_um": self.pv_um,
            "max_at_mm": list(self.max_at_mm),
            "n_missed": self.n_missed,
        }

    def __str__(self) -> str:
        return (
            f"normal error ({self.workpiece}, tool axis {self.tool_axis}): "
            f"max |n| = {self.max_abs_um:.4g} µm at ({self.max_at_mm[0]:.3g}, "
            f"{self.max_at_mm[1]:.3g}) mm, RMS = {self.rms_um:.4g} µm"
        )


def normal_error(
    workpiece: Workpiece | str,
    g: ArrayLike,
    *,
    grid_mm: float = 0.5,
    grid: float | None = None,
    tool_axis: ToolAxis = "normal",
) -> NormalErrorResult:
    """Normal contour error map of a positioning error over the clear aperture.

    Parameters
    ----------
    workpiece : Workpiece or str
        The part (or a path / shipped name for :func:`load_workpiece`).
    g : array_like, shape (6,)
        Positioning error [x, y, z, a, b, c] (mm, deg).
    grid_mm : float
        Grid spacing, mm. ``grid`` is accepted as an alias (giving both, with
        different values, is an error).
    tool_axis : {"normal", "z"}
        See :func:`normal_error_at`.

    Returns
    -------
    NormalErrorResult

    Examples
    --------
    >>> import mrfpos
    >>> r = mrfpos.normal_error("sphere", [0, 0, 0.005, 0, 0, 0])
    >>> round(r.max_abs_um, 3)
    5.0
    """
    wp = load_workpiece(workpiece)
    if grid is not None and grid_mm != 0.5 and grid != grid_mm:
        raise InputError(f"grid: given twice, as grid={grid} and grid_mm={grid_mm}")
    spacing = float(grid if grid is not None else grid_mm)
    g = np.array(g, dtype=float)  # a copy: the result must not alias the caller's array
    xs = aperture_grid(wp.aperture_mm, spacing)
    X, Y = np.meshgrid(xs, xs)
    inside = wp.in_aperture(X, Y)
    values = np.full(X.shape, np.nan)
    values[inside] = normal_error_at(wp.surface, g, X[inside], Y[inside], tool_axis=tool_axis)
    n_missed = int(np.count_nonzero(inside & ~np.isfinite(values)))
    um = values * 1e3
    valid = np.isfinite(um)
    if not valid.any():
        raise InputError(
            f"pose {g.tolist()}: the tool axis misses the displaced surface everywhere"
        )
    v = um[valid]
    k = int(np.nanargmax(np.abs(um)))  # NaN outside the aperture never wins
    j, i = np.unravel_index(k, um.shape)
    return NormalErrorResult(
        x_mm=xs,
        y_mm=xs.copy(),
        map_um=um,
        pose=g,
        tool_axis=tool_axis,
        max_abs_um=float(np.max(np.abs(v))),
        rms_um=float(np.sqrt(np.mean(v * v))),
        mean_um=float(np.mean(v)),
        pv_um=float(np.ptp(v)),
        max_at_mm=(float(xs[i]), float(xs[j])),
        n_missed=n_missed,
        workpiece=wp.name,
    )


#: Table 2 of the paper: magnitudes swept per DOF (X, Z in mm; A in degrees). Y and B
#: take the X and A values.
TABLE2_MAGNITUDES: dict[str, tuple[float, ...]] = {
    "x": (0.005, 0.01, 0.015, 0.02, 0.025, 0.03, 0.04, 0.05, 0.06, 0.08, 0.1),
    "z": (0.005, 0.01, 0.015, 0.02, 0.025, 0.03, 0.04, 0.05, 0.06, 0.08, 0.1),
    "a": (0.005, 0.01, 0.015, 0.04, 0.05, 0.06, 0.08, 0.1, 0.12, 0.16, 0.2),
}
TABLE2_MAGNITUDES["y"] = TABLE2_MAGNITUDES["x"]
TABLE2_MAGNITUDES["b"] = TABLE2_MAGNITUDES["a"]

#: The combined case of Table 2 (and the paper's tolerance set, §2.3).
TABLE2_COMBINED: tuple[float, ...] = (0.01, 0.01, 0.005, 0.005, 0.005, 0.0)

#: The paper's readings of Fig. 7e/f on its sphere: DOF -> (error, max normal error µm).
PAPER_FIG7: dict[str, tuple[float, float]] = {
    "z": (0.02, 20.0),
    "a": (0.04, 20.0),
    "x": (0.08, 20.0),
}
#: The paper's maximum normal error for the combined case (Fig. 7d), µm.
PAPER_COMBINED_UM = 9.53


@dataclass(frozen=True)
class NormalErrorSweep:
    """Maximum normal error against the magnitude of each DOF's error (Fig. 7e/f).

    Attributes
    ----------
    workpiece : str
    magnitudes : dict of str to (n,) ndarray
        The swept errors per DOF (mm or deg).
    max_abs_um : dict of str to (n,) ndarray
        Maximum |normal error| at each magnitude, µm.
    combined_pose : (6,) ndarray
    combined_max_abs_um : float
    slope_um_per_unit : dict of str to float
        Least-squares slope of max |n| against magnitude (µm per mm or per deg).
    """

    workpiece: str
    tool_axis: str
    magnitudes: dict[str, Array]
    max_abs_um: dict[str, Array]
    combined_pose: Array
    combined_max_abs_um: float
    slope_um_per_unit: dict[str, float]

    def to_dict(self) -> dict[str, object]:
        """JSON-ready form."""
        return {
            "workpiece": self.workpiece,
            "tool_axis": self.tool_axis,
            "dofs": {
                k: {
                    "magnitudes": self.magnitudes[k].tolist(),
                    "max_abs_um": self.max_abs_um[k].tolist(),
                    "slope_um_per_unit": self.slope_um_per_unit[k],
                }
                for k in self.magnitudes
            },
            "combined": {
                "pose": self.combined_pose.tolist(),
                "max_abs_um": self.combined_max_abs_um,
            },
        }


def normal_error_sweep(
    workpiece: Workpiece | str,
    *,
    dofs: tuple[str, ...] = ("x", "y", "z", "a", "b"),
    magnitudes: dict[str, tuple[float, ...]] | None = None,
    combined: ArrayLike = TABLE2_COMBINED,
    grid_mm: float = 0.5,
    tool_axis: ToolAxis = "normal",
) -> NormalErrorSweep:
    """Sweep each DOF over the Table 2 magnitudes and report max |normal error|.

    Parameters
    ----------
    workpiece : Workpiece or str
    dofs : tuple of str
        DOF names to sweep (of x, y, z, a, b, c).
    magnitudes : dict, optional
        DOF name -> errors to sweep (mm for x, y, z; deg for a, b, c); default
        :data:`TABLE2_MAGNITUDES`.
    combined : (6,) array_like
        One combined error (mm, deg), default Table 2's.
    grid_mm : float
        Grid spacing, mm.
    tool_axis : {"normal", "z"}

    Returns
    -------
    NormalErrorSweep
    """
    wp = load_workpiece(workpiece)
    mags = dict(TABLE2_MAGNITUDES if magnitudes is None else magnitudes)
    index = {name: k for k, name in enumerate(DOF_NAMES)}
    out_mag: dict[str, Array] = {}
    out_max: dict[str, Array] = {}
    slopes: dict[str, float] = {}
    for dof in dofs:
        values = np.asarray(mags.get(dof, TABLE2_MAGNITUDES.get(dof, ())), dtype=float)
        maxima = []
        for v in values:
            g = np.zeros(6)
            g[index[dof]] = v
            maxima.append(normal_error(wp, g, grid_mm=grid_mm, tool_axis=tool_axis).max_abs_um)
        out_mag[dof] = values
        out_max[dof] = np.asarray(maxima)
        slopes[dof] = float(values @ out_max[dof] / (values @ values)) if values.size else 0.0
    gc = np.asarray(combined, dtype=float)
    comb = normal_error(wp, gc, grid_mm=grid_mm, tool_axis=tool_axis).max_abs_um
    return NormalErrorSweep(wp.name, tool_axis, out_mag, out_max, gc, comb, slopes)
