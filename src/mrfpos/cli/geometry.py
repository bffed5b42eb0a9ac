"""``mrfpos normal-error``: the normal contour error of a positioning error (§2.3)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer
from rich.table import Table

from ..errors import InputError
from ..geometry import (
    DOF_NAMES,
    DOF_UNITS,
    load_workpiece,
    normal_error,
    normal_error_sweep,
    parse_pose,
)
from ..geometry.contour import PAPER_COMBINED_UM, PAPER_FIG7
from ._common import WORKPIECE_HELP, checked, console, emit_json


def normal_error_command(
    workpiece: str = typer.Option(None, "--workpiece", "-w", help=WORKPIECE_HELP),
    pose: str = typer.Option(
        None, "--pose", help="Positioning error x,y,z,a,b,c (mm, deg), e.g. 0.01,0,0,0,0,0."
    ),
    grid: float = typer.Option(
        0.5, "--grid", help="Grid spacing, mm.", callback=checked("pixel_mm")
    ),
    tool_axis: str = typer.Option("normal", "--tool-axis", help="normal (five-axis) or z."),
    sweep: bool = typer.Option(
        False, "--sweep", help="Sweep each DOF over the paper's Table 2 (Fig. 7e/f)."
    ),
    plot: Path = typer.Option(None, "--plot", help="Write the map (or sweep) figure to a PNG."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON on stdout."),
) -> None:
    """Normal contour error map of a positioning error, or the Table 2 sweep."""
    if tool_axis not in ("normal", "z"):
        raise InputError(f"--tool-axis: expected 'normal' or 'z', got {tool_axis!r}")
    if sweep:
        if pose is not None:
            raise InputError("--pose: not used with --sweep (the sweep sets its own errors)")
        wp = load_workpiece(workpiece or "sphere")
        result = normal_error_sweep(wp, grid_mm=grid, tool_axis=tool_axis)  # type: ignore[arg-type]
        from ..report.figures import plot_normal_error_sweep

        out = plot or Path("normal-error-sweep.png")
        plot_normal_error_sweep(result, out)
        if as_json:
            emit_json(result.to_dict() | {"plot": str(out)})
            return
        _print_sweep(result)
        console.print(f"figure: {out}")
        return
    if workpiece is None:
        raise InputError("--workpiece: required (a TOML file or flat, sphere, asphere-1)")
    if pose is None:
        raise InputError("--pose: required (x,y,z,a,b,c in mm and deg)")
    wp = load_workpiece(workpiece)
    result = normal_error(wp, parse_pose(pose), grid_mm=grid, tool_axis=tool_axis)  # type: ignore[arg-type]
    if plot is not None:
        from ..report.figures import plot_normal_error

        plot_normal_error(result, plot)
    if as_json:
        emit_json(result.summary() | ({"plot": str(plot)} if plot else {}))
        return
    console.print(str(wp))
    console.print(
        f"pose error {', '.join(f'{v:g}' for v in result.pose)} (mm, deg); "
        f"tool axis {result.tool_axis}; grid {grid:g} mm"
    )
    console.print(
        f"max |n| = {result.max_abs_um:.4f} µm at ({result.max_at_mm[0]:.2f}, "
        f"{result.max_at_mm[1]:.2f}) mm; RMS = {result.rms_um:.4f} µm; "
        f"PV = {result.pv_um:.4f} µm"
    )
    if result.n_missed:
        console.print(f"[yellow]warning: {result.n_missed} grid points missed the surface")
    if plot is not None:
        console.print(f"figure: {plot}")


def _print_sweep(result) -> None:  # type: ignore[no-untyped-def]
    units = dict(zip(DOF_NAMES, DOF_UNITS, strict=True))
    table = Table(title=f"Max normal contour error, {result.workpiece} (µm), Fig. 7e/f")
    table.add_column("DOF")
    table.add_column("magnitudes")
    table.add_column("max |n| (µm)")
    table.add_column("slope")
    for dof, mags in result.magnitudes.items():
        table.add_row(
            dof.upper(),
            " ".join(f"{m:g}" for m in mags) + f" {units[dof]}",
            " ".join(f"{v:.2f}" for v in result.max_abs_um[dof]),
            f"{result.slope_um_per_unit[dof]:.4g} µm/{units[dof]}",
        )
    console.print(table)
    for dof, (mag, paper) in PAPER_FIG7.items():
        k = int(np.argmin(np.abs(result.magnitudes[dof] - mag)))
        ours = result.max_abs_um[dof][k]
        console.print(
            f"{dof.upper()} = {mag:g} {units[dof]}: ours {ours:.2f} µm, paper {paper:.2f} µm"
        )
    console.print(
        f"combined {', '.join(f'{v:g}' for v in result.combined_pose)}: ours "
        f"{result.combined_max_abs_um:.2f} µm, paper {PAPER_COMBINED_UM} µm"
    )


def register(app: typer.Typer) -> None:
    app.command("normal-error")(normal_error_command)
