"""Tables, figures and the HTML page of ``mrfpos run``, and the writing of all its outputs.

The run's page follows the demo's (:mod:`.demo`) without the ground truth: the located
pose with its 1σ and the verdict (:func:`mrfpos.probe.limits.judge`: the predicted η at
the located uncertainty first, then each DOF against the tolerance in use) in place of the
error against a hidden pose.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from .._io import output_folder, write_json_atomic
from ..geometry.pose import DOF_NAMES, DOF_UNITS
from ..machine.offsets import ROTATION_ORDER
from ..report.html import HtmlReport
from ..report.units import dof_unit, dof_value
from .job import Job
from .run import JobResult, raised_outside_dwell_area, write_job_files

__all__ = [
    "POSE_HEADER",
    "PREDICTION_HEADER",
    "inputs_rows",
    "pose_rows",
    "prediction_rows",
    "program_rows",
    "vision_rows",
    "write_job_figures",
    "write_job_outputs",
    "write_job_report",
]

POSE_HEADER = ["DOF", "vision", "located", "1σ", "2σ", "limit", "2σ ok"]


def _with_unit(k: int, value: float, spec: str = ".2f") -> str:
    return f"{dof_value(k, value, signed=False, spec=spec)} {dof_unit(k)}"


def pose_rows(result: JobResult) -> list[list[object]]:
    """Per DOF: the camera's value and the located pose (mm, deg), 1σ and 2σ (µm, m°),
    the limit of the tolerance in use and whether 2σ is inside it."""
    loc = result.localization
    vis: dict[str, float] = {}
    if result.vision is not None:
        vis = {"x": result.vision.x, "y": result.vision.y, "c": result.vision.c}
    rows: list[list[object]] = []
    for k, d in enumerate(DOF_NAMES):
        t = loc.tolerance[d]
        rows.append(
            [
                d.upper(),
                f"{vis[d]:+.6f} {DOF_UNITS[k]}" if d in vis else "—",
                f"{loc.pose[k]:+.6f} {DOF_UNITS[k]}",
                _with_unit(k, loc.std[k]),
                _with_unit(k, 2 * loc.std[k]),
                _with_unit(k, t["limit"], spec="g"),
                bool(t["ok"]),
            ]
        )
    return rows


INPUTS_HEADER = ["input", "file or value"]


def inputs_rows(job: Job, tip_radius_source: str = "") -> list[list[object]]:
    """The job's inputs: every file it names and the noise figures (and the tip radius
    used, where it came from: :attr:`~mrfpos.workflow.run.JobInputs.tip_radius_source`)."""
    d = job.to_dict()
    rows: list[list[object]] = [["job file", d["job"]], ["workpiece", d["workpiece"]]]
    if job.has_vision:
        rows.append(["shots manifest", d["vision"]["shots"]])
        rows.append(["calibration", d["vision"]["calibration"] or "(the manifest's)"])
    pr = d["probe"]
    if pr["points"] is not None:
        rows.append(["probe points", pr["points"]])
    else:
        rows.append(["probe log", f"{pr['log']} (plan {pr['plan']})"])
    if pr["stylus"] is not None:
        rows.append(["stylus calibration", pr["stylus"]])
    r = job.probe.tip_radius_mm
    rows.append(["tip radius", tip_radius_source or ("-" if r is None else f"{r:g} mm")])
    sigma = job.probe.sigma_mm
    rows.append(
        ["probe σ", "Table 5 noise model" if sigma is None else f"{1e3 * sigma:g} µm"],
    )
    v = job.vision
    if v is not None and (v.sigma_mm is not None or v.sigma_c_deg is not None):
        rows.append(["vision σ (job)", f"{v.sigma_mm} mm, {v.sigma_c_deg} deg"])
    rows.append(["localization method", job.probe.method])
    if job.polishing.surface is not None:
        rows.append(["surface map", d["polishing"]["surface"]])
        rows.append(["removal function", d["polishing"]["removal"]])
        rows.append(["dwell spacing", f"{job.polishing.spacing_mm:g} mm"])
    if job.polishing.dwell is not None:
        rows.append(["dwell map", d["polishing"]["dwell"]])
    return rows


VISION_HEADER = ["quantity", "value"]


def vision_rows(result: JobResult) -> list[list[object]]:
    """The camera's result: centre, C, their σ, the outline and the calibration."""
    v = result.vision
    if v is None:
        return []
    rows: list[list[object]] = [
        ["centre x, y (mm)", f"{v.x:+.6f}, {v.y:+.6f}"],
        ["σ x, y (µm)", f"{1e3 * v.std[0]:.2f}, {1e3 * v.std[1]:.2f}"],
        ["C (deg)", f"{v.c:+.6f} ± {v.std[2]:.5f}"],
        [
            "outline diameter (mm)",
            f"{v.diameter_mm:.5f}"
            + ("" if v.diameter_nominal_mm is None else f" (nominal {v.diameter_nominal_mm:g})"),
        ],
        ["circle-fit residual (µm RMS)", f"{v.residual_rms_um:.3f}"],
        ["edge points", v.n_edge_points],
        ["eqs. 18–19 centre (mm)", f"{v.centre_paper[0]:+.6f}, {v.centre_paper[1]:+.6f}"],
    ]
    cal = result.inputs.calibration
    if cal is not None:
        rows.append(
            [
                "calibration",
                f"RMS {1e3 * cal.rms_residual_mm:.2f} µm, pixel "
                f"{1e3 * cal.pixel_size_mm[0]:.4f} × {1e3 * cal.pixel_size_mm[1]:.4f} µm, "
                f"axis rotation {cal.rotation_deg:.4f}°",
            ]
        )
    prior = result.vision_prior
    if prior is not None and prior.std_from == "job":
        s = prior.std
        rows.append(["σ given to the localization", f"{1e3 * s[0]:g} µm, {s[2]:g} deg (job file)"])
    return rows


PREDICTION_HEADER = ["case", "pose error", "PV (nm)", "RMS (nm)", "ratio PV / RMS", "η"]


def prediction_rows(result: JobResult) -> list[list[object]]:
    """Polishing predicted: before, at the located pose, each DOF at ±2σ, the combined 2σ."""
    p, u = result.predicted, result.uncertainty
    if p is None:
        return []
    at = result.polishing_summary()["predicted"]  # type: ignore[index]
    rows: list[list[object]] = [
        ["initial map", "—", f"{p.pv_before_nm:.2f}", f"{p.rms_before_nm:.3f}", "—", "—"],
        [
            "at the located pose",
            "0",
            f"{at['pv_after_nm']:.2f}",
            f"{at['rms_after_nm']:.3f}",
            f"{at['pv_ratio']:.2f} / {at['rms_ratio']:.2f}",
            "100 %",
        ],
    ]
    if u is None:
        return rows
    for k, d in enumerate(DOF_NAMES):
        case = u.per_dof[d]
        for j, sign in enumerate("−+"):
            rows.append(
                [
                    f"{d.upper()} at {sign}{u.k_sigma:g}σ",
                    f"{dof_value(k, case['error'][j])} {dof_unit(k)}",
                    f"{case['pv_after_nm'][j]:.2f}",
                    f"{case['rms_after_nm'][j]:.3f}",
                    f"{p.pv_before_nm / case['pv_after_nm'][j]:.2f} / "
                    f"{p.rms_before_nm / case['rms_after_nm'][j]:.2f}",
                    f"{100 * case['eta'][j]:.1f} %",
                ]
            )
    c = u.combined_stats
    rows.append(
        [
            f"all DOF at +{u.k_sigma:g}σ",
            "combined",
            f"{c['pv_after_nm']:.2f}",
            f"{c['rms_after_nm']:.3f}",
            f"{c['pv_ratio']:.2f} / {c['rms_ratio']:.2f}",
            f"{100 * c['eta']:.1f} %",
        ]
    )
    return rows


PROGRAM_HEADER = ["quantity", "value"]


def program_rows(result: JobResult, program_file: str = "") -> list[list[object]]:
    """The corrected program's summary."""
    prog = result.program
    if prog is None:
        return []
    s = prog.summary()
    ny, nx = s["grid"]
    rows: list[list[object]] = [
        ["file", program_file or "—"],
        ["dwell grid", f"{ny} × {nx} points, SHA-256 {s['dwell_sha256'][:16]}…"],
        [
            "tool",
            ("five-axis, along the surface normal" if s["five_axis"] else "three-axis, +Z")
            + f"; raster along {s['raster_axis']}",
        ],
        ["moves", s["n_moves"]],
        [
            "feed (mm/min)",
            f"{s['feed_range_mm_min'][0]:.1f} … {s['feed_range_mm_min'][1]:.1f} "
            f"(max {s['max_feed_mm_min']:g})",
        ],
        [
            "time",
            f"{s['total_time_s'] / 60:.2f} min (dwell {s['dwell_time_s']:.1f} s, "
            f"links {s['link_time_s']:.1f} s)",
        ],
        [
            "dwell raised to the feed limit",
            f"{s['n_raised']} points (+{s['added_dwell_s']:.2f} s)"
            + (
                ""
                if result.plan is None
                else f", {raised_outside_dwell_area(prog, result.plan)} of them outside the "
                "dwell area (crossed at full feed)"
            ),
        ],
        ["chord error (µm)", f"{s['chord_error_um']:.4f}"],
        [
            "machine extent X, Y, Z (mm)",
            " … ".join(", ".join(f"{v:.3f}" for v in corner) for corner in s["machine_extent_mm"]),
        ],
    ]
    if "ab_range_deg" in s:
        lo, hi = s["ab_range_deg"]
        rows.append(
            ["A, B range (deg)", f"A {lo[0]:.4f} … {hi[0]:.4f}, B {lo[1]:.4f} … {hi[1]:.4f}"]
        )
    return rows


def _names(result: JobResult, folder: str | Path | None) -> dict[str, Path]:
    job = result.job
    if folder is not None:
        job = dataclasses.replace(job, outputs=Path(folder))
    return job.output_files()


_SIDE_TAG = {"+x": "px", "-x": "nx", "+y": "py", "-y": "ny"}


def write_job_figures(result: JobResult, folder: str | Path | None = None) -> dict[str, Path]:
    """Write the run's PNG figures; returns role → path (roles of ``Job.output_files``)."""
    from ..probe.plot import plot_localization
    from ..report.figures import plot_normal_error
    from ..report.machine import plot_program
    from ..report.polishing import plot_maps
    from ..vision.plot import plot_shot

    names = _names(result, folder)
    out: dict[str, Path] = {}
    if result.vision is not None:
        for shot in result.vision.shots:
            side = getattr(shot, "side", None)
            role = (
                f"figure_shot-edge-{_SIDE_TAG[side]}"
                if side in _SIDE_TAG
                else f"figure_shot-marker-{shot.index}"
            )
            out[role] = plot_shot(shot, names[role])
    job = result.job
    out["figure_probe"] = plot_localization(
        job.workpiece,
        {job.probe.method: result.localization},
        result.inputs.probe_points,
        names["figure_probe"],
    )
    if result.uncertainty is not None:
        out["figure_maps"] = plot_maps(result.uncertainty.combined, names["figure_maps"])
        out["figure_normal-error"] = plot_normal_error(
            result.uncertainty.normal_error, names["figure_normal-error"]
        )
    if result.program is not None:
        out["figure_program"] = plot_program(result.program, names["figure_program"])
    return out


_CAPTIONS = {
    "figure_probe": "probe contacts with their residuals, and each DOF's 2σ against its tolerance",
    "figure_maps": "initial map, residual predicted at the located pose, and the residual "
    "with every DOF at +2σ",
    "figure_normal-error": "normal contour error of the combined 2σ pose (µm)",
    "figure_program": "the corrected program: dwell map, machine-frame path by feed, head angles",
}


def write_job_report(
    result: JobResult,
    path: str | Path,
    figures: dict[str, Path],
    files: dict[str, Path] | None = None,
) -> Path:
    """One self-contained HTML page: the tables and every figure."""
    job = result.job
    loc = result.localization
    page = HtmlReport(f"mrfpos run: {job.name}")
    page.paragraph(
        f"{job.description + '. ' if job.description else ''}Workpiece {job.workpiece.name} "
        f"({job.workpiece.surface.describe()}); run {result.created}."
    )
    page.heading("Inputs")
    page.table(INPUTS_HEADER, inputs_rows(job, result.inputs.tip_radius_source))
    if result.vision is not None:
        page.heading("Vision: centre and C angle (§3.2)")
        page.table(VISION_HEADER, vision_rows(result))
        for note in result.vision.notes:
            page.paragraph(f"note: {note}", css="note")
        for role, fig in figures.items():
            if role.startswith("figure_shot-edge-"):
                page.figure(fig, f"{fig.stem[4:]}: edge points and their polynomial fit")
            elif role.startswith("figure_shot-marker-"):
                page.figure(fig, f"{fig.stem[4:]}: the marker's four fitted sides and centre")
    page.heading(f"Located pose ({loc.method}) and verdict")
    verdict = result.judgement
    page.paragraph(verdict.headline() + ".", css="" if verdict.within else "bad")
    page.table(POSE_HEADER, pose_rows(result))
    for note in verdict.notes:
        page.paragraph(f"note: {note}", css="note")
    page.paragraph(
        f"Probe residual RMS {loc.residual_rms_um:.3g} µm over "
        f"{result.inputs.probe_points.shape[0]} points; χ²/dof {loc.chi2_per_dof:.3g} "
        f"({loc.dof} dof; near 1 when the stated noise is right)."
    )
    for w in loc.warnings:
        page.paragraph(f"note: {w}", css="note")
    if "figure_probe" in figures:
        page.figure(figures["figure_probe"], _CAPTIONS["figure_probe"])
    if result.predicted is not None:
        page.heading("Polishing prediction")
        plan = result.plan
        assert plan is not None
        page.paragraph(
            f"Dwell map planned on the located part: {plan.removal.describe()}; spacing "
            f"{plan.grid.spacing_mm:g} mm, clear aperture {plan.clear_aperture_mm:g} mm, "
            f"total dwell {plan.dwell.total_s / 60:.1f} min. η at the located uncertainty: "
            "each DOF alone at ±2σ, then every DOF at +2σ at once (pessimistic)."
        )
        page.table(PREDICTION_HEADER, prediction_rows(result))
        for role in ("figure_maps", "figure_normal-error"):
            if role in figures:
                page.figure(figures[role], _CAPTIONS[role])
    if result.program is not None:
        page.heading("Corrected program")
        prog_file = "" if files is None or "program" not in files else files["program"].name
        page.table(PROGRAM_HEADER, program_rows(result, prog_file))
        if "figure_program" in figures:
            page.figure(figures["figure_program"], _CAPTIONS["figure_program"])
    if result.offsets:
        page.heading("Work offsets")
        rows = []
        for c in result.offsets:
            f = "" if files is None else files.get(f"offset_{c}", Path("")).name
            rows.append([c, f, ROTATION_ORDER[c]])
        page.table(["control", "file", "rotation order"], rows)
    if files:
        page.heading("Files written")
        page.table(["role", "file"], [[k, v.name] for k, v in files.items()])
    return page.write(path)


def write_job_outputs(
    result: JobResult, folder: str | Path | None = None, *, step: Any = None
) -> dict[str, Path]:
    """Write every output of a run: machine files, figures, ``report.html`` and, last,
    ``summary.json`` (which lists them all). The set is written whole
    (:func:`mrfpos._io.output_folder`): into a fresh temporary folder, then moved into
    place, so the folder holds this run's files or, after a failure, what it held.

    Parameters
    ----------
    result : JobResult
    folder : path, optional
        Output folder (default: the job's ``outputs``).
    step : callable, optional
        Called with a short label before each long step.

    Returns
    -------
    dict
        Role → path, in the order written.
    """
    say = step or (lambda _label: None)
    target = Path(folder) if folder is not None else result.job.outputs
    with output_folder(target) as tmp:
        names = _names(result, tmp)
        say("program, offsets, localization")
        files = write_job_files(result, tmp)
        say("figures")
        figures = write_job_figures(result, tmp)
        files.update(figures)
        every = {**files, "report": names["report"], "summary": names["summary"]}
        say("report")
        write_job_report(result, names["report"], figures, every)
        files["report"] = names["report"]
        files["summary"] = names["summary"]
        listing = [p.name for p in files.values()]
        write_json_atomic(names["summary"], result.summary(files=listing))
    return {role: target / p.name for role, p in files.items()}
