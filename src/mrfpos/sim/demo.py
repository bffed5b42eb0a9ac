"""The demo: the paper's self-positioning story and its §4 experiment on the virtual machine.

For each of the paper's parts (flat, sphere, asphere #1):

1. the part is put on the table at a hidden pose drawn from the manual-alignment
   error model (:mod:`.alignment`);
2. the self-positioning sequence runs (:class:`.virtual.VirtualMachine`): calibration
   (once), six camera shots, vision, nine probe points, localization with our joint
   estimator, and again from the same data with the paper's stepwise NSGA-II method;
3. the located pose is judged against the tolerance in use
   (:func:`mrfpos.probe.limits.judge`: the shipped part's own budget by default, or
   ``paper``, or a tolerance JSON), with the predicted η at its 2σ uncertainty (every DOF
   at +2σ at once, polished with the process model);
4. the §4 experiment in simulation, with the process model
   (:mod:`mrfpos.polishing.process`) in ``trials`` realisations: the same initial map and
   removal function polished with the traditional alignment's error (trial 0: the hidden
   pose itself, the program assuming the nominal pose; the other trials: further draws of
   the same alignment model) and with each estimator's self-positioning residual
   (Tables 8 and 9). Every alignment sees the same process realisations;
5. the set-up time model of both procedures (:mod:`mrfpos.machine.timing`).

Everything here computes; figures and the HTML page are :mod:`mrfpos.report.demo`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from ..geometry.contour import NormalErrorResult, normal_error
from ..geometry.workpiece import SHIPPED_WORKPIECES, Workpiece, load_workpiece
from ..machine.timing import SelfPositioningTimes, setup_comparison
from ..polishing.defaults import default_surface_map
from ..polishing.executors import get_executor
from ..polishing.plan import PolishingPlan, plan_options_for, plan_polishing
from ..polishing.process import ProcessModel, resolve_process
from ..polishing.removal import RemovalFunction, default_removal
from ..polishing.sweeps import ToleranceResult
from ..polishing.sweeps import tolerance as tolerance_analysis
from ..polishing.trials import TrialSummary, simulate_trials, trial_count
from ..probe.limits import K_SIGMA, ToleranceLimits, Verdict, judge, load_tolerance
from .alignment import ManualAlignmentModel, manual_alignment_model
from .virtual import CalibrationRun, SelfPositioningRun, VirtualMachine

__all__ = [
    "DEMO_TRIALS",
    "PAPER_TABLES_8_9",
    "DemoPart",
    "DemoResult",
    "load_parts",
    "run_demo",
]

Array = NDArray[np.float64]

#: Tables 8 (flat) and 9 (sphere) of the paper: PV and RMS before and after (nm), the
#: convergence ratios and the set-up time (min).
PAPER_TABLES_8_9: dict[str, dict[str, dict[str, float]]] = {
    "flat": {
        "traditional": {
            "pv_before_nm": 98.7, "rms_before_nm": 15.8, "pv_after_nm": 58.9,
            "rms_after_nm": 6.7, "pv_ratio": 1.68, "rms_ratio": 2.36, "setup_min": 30.0,
        },
        "self_positioning": {
            "pv_before_nm": 74.5, "rms_before_nm": 18.4, "pv_after_nm": 40.0,
            "rms_after_nm": 5.5, "pv_ratio": 1.86, "rms_ratio": 3.35, "setup_min": 10.0,
        },
    },
    "sphere": {
        "traditional": {
            "pv_before_nm": 62.2, "rms_before_nm": 11.1, "pv_after_nm": 40.3,
            "rms_after_nm": 6.2, "pv_ratio": 1.54, "rms_ratio": 1.79, "setup_min": 50.0,
        },
        "self_positioning": {
            "pv_before_nm": 70.3, "rms_before_nm": 13.0, "pv_after_nm": 38.0,
            "rms_after_nm": 5.1, "pv_ratio": 1.85, "rms_ratio": 2.55, "setup_min": 10.0,
        },
    },
}  # fmt: skip

#: Initial RMS of the demo's maps, nm: the paper's flat started near 16–18 nm, its
#: sphere near 11–13 nm (Tables 8 and 9).
_INITIAL_RMS_NM = {"plane": 16.0}
_CURVED_RMS_NM = 12.0

#: Realisations of the process model per part in the demo's §4 experiment.
DEMO_TRIALS = 8

#: A reduced η sweep for the demo's figure (the full one is ``mrfpos tolerance``).
_DEMO_SWEEPS: dict[str, tuple[float, ...]] = {
    "x": (0.1, 0.4, 1.0),
    "c": (1.0, 10.0, 20.0),
    "z": (0.005, 0.01, 0.02),
    "a": (0.005, 0.01, 0.02),
    "normal": (-0.02, -0.01, 0.01, 0.02),
}

#: The demo's alignments: key in ``summary.json`` → label in the tables.
ALIGNMENTS = {
    "traditional": "traditional (alignment model)",
    "self_positioning": "self, joint (ours)",
    "self_positioning_paper": "self, paper's NSGA-II",
}


@dataclass(frozen=True)
class DemoPart:
    """One part of the demo: self-positioning, verdict, and the §4 experiment.

    Attributes
    ----------
    name : str
    run : SelfPositioningRun
        With the joint estimator.
    paper_run : SelfPositioningRun or None
        The paper's stepwise method on the same shots and probe readings.
    normal_error_residual, normal_error_traditional : NormalErrorResult
    polishing : dict of str to TrialSummary
        Per alignment (:data:`ALIGNMENTS`): the part polished in every trial.
    verdict : Verdict
        The located pose against the tolerance in use.
    alignment_model : ManualAlignmentModel
        The traditional alignment's error model.
    setup : dict
    """

    name: str
    run: SelfPositioningRun
    paper_run: SelfPositioningRun | None
    normal_error_residual: NormalErrorResult
    normal_error_traditional: NormalErrorResult
    polishing: dict[str, TrialSummary]
    verdict: Verdict
    alignment_model: ManualAlignmentModel
    setup: dict[str, Any]

    @property
    def traditional(self) -> TrialSummary:
        return self.polishing["traditional"]

    @property
    def self_positioning(self) -> TrialSummary:
        return self.polishing["self_positioning"]

    def gain(self, key: str = "self_positioning") -> float:
        """Relative gain of an alignment's RMS convergence ratio over the traditional."""
        a = self.polishing[key].summary()["rms_ratio"]
        return float(a / self.traditional.summary()["rms_ratio"] - 1.0)

    def summary(self) -> dict[str, Any]:
        """The contract's per-part block of ``summary.json`` (plus further keys)."""
        out = self.run.summary()
        out["within_tolerance"] = self.verdict.within
        out["verdict"] = self.verdict.to_dict()
        out["normal_error"] = {
            "residual_max_abs_um": self.normal_error_residual.max_abs_um,
            "traditional_max_abs_um": self.normal_error_traditional.max_abs_um,
        }
        out["eta_residual"] = float(np.mean(self.self_positioning.eta))
        polishing: dict[str, Any] = {}
        for key, ts in self.polishing.items():
            block = ts.summary()
            block["pose_error"] = ts.poses[0].tolist()
            block["label"] = ALIGNMENTS[key]
            if key != "traditional":
                block["gain_over_traditional"] = self.gain(key)
            polishing[key] = block
        polishing["traditional"]["alignment_model"] = {
            "name": self.alignment_model.name,
            "source": "mrfpos.sim.alignment (dial-indicator acceptance bands, judgement figures)",
            "dofs": self.alignment_model.describe(),
        }
        out["polishing"] = polishing
        if self.paper_run is not None:
            out["paper_method"] = {
                "located_pose": self.paper_run.localization.pose.tolist(),
                "error": self.paper_run.error.tolist(),
                "warnings": list(self.paper_run.localization.warnings),
            }
        if self.name in PAPER_TABLES_8_9:
            out["paper"] = PAPER_TABLES_8_9[self.name]
        out["setup_time"] = self.setup
        return out


@dataclass(frozen=True)
class DemoResult:
    """The whole demo."""

    seed: int
    calibration: CalibrationRun
    parts: dict[str, DemoPart]
    eta_sweep: ToleranceResult | None
    seconds: float
    machine: VirtualMachine = field(repr=False, default_factory=VirtualMachine)
    process: ProcessModel = field(default_factory=ProcessModel)
    trials: int = DEMO_TRIALS

    def summary(self) -> dict[str, Any]:
        """The contract's ``summary.json``."""
        cal = self.calibration.calibration
        return {
            "seed": self.seed,
            "calibration": {
                "rms_residual_mm": cal.rms_residual_mm,
                "matrix": np.asarray(cal.matrix).tolist(),
                "true_matrix": self.calibration.true_matrix.tolist(),
            },
            "process": self.process.to_dict(),
            "trials": self.trials,
            "parts": {name: part.summary() for name, part in self.parts.items()},
            "eta_sweep": None if self.eta_sweep is None else self.eta_sweep.to_dict(),
            "seconds": self.seconds,
        }


def _initial_rms_nm(kind: str) -> float:
    return _INITIAL_RMS_NM.get(kind, _CURVED_RMS_NM)


def initial_map(workpiece: Workpiece, *, pixel_mm: float, seed: int, clear_aperture: float = 0.95):  # type: ignore[no-untyped-def]
    """The demo's initial map of a part: its RMS in the clear aperture is the paper's
    (Tables 8–9 quote the 95 % clear aperture)."""
    m = default_surface_map(diameter_mm=workpiece.aperture_mm, pixel_mm=pixel_mm, seed=seed)
    X, Y = m.grid()
    inside = np.hypot(X, Y) <= 0.5 * clear_aperture * workpiece.aperture_mm
    v = m.height_nm[inside & m.valid]
    rms = float(np.sqrt(np.mean((v - v.mean()) ** 2)))
    return m.with_heights(m.height_nm * (_initial_rms_nm(workpiece.surface.kind) / rms))


def part_plan(
    workpiece: Workpiece,
    model: ProcessModel,
    *,
    grid_mm: float,
    seed: int,
    removal: RemovalFunction | None = None,
) -> PolishingPlan:
    """The dwell plan of a part's initial map (:func:`initial_map`, seeded by ``seed``),
    with the feed limit of the process model's machine (the demo's §4 experiment)."""
    surface_map = initial_map(workpiece, pixel_mm=grid_mm, seed=seed)
    opts = plan_options_for(model, {"spacing_mm": grid_mm})
    return plan_polishing(surface_map, removal or default_removal(), workpiece=workpiece, **opts)


def load_parts(parts: tuple[str, ...]) -> list[Workpiece]:
    """Load the demo's workpieces, refusing two with the same name (results are by name).

    Raises
    ------
    InputError
        An unknown name or bad file (from :func:`load_workpiece`), or a repeated name.
    """
    workpieces = [load_workpiece(p) for p in parts]
    seen: dict[str, str] = {}
    for given, wp in zip(parts, workpieces, strict=True):
        if wp.name in seen:
            raise InputError(
                f"--parts: {given!r} and {seen[wp.name]!r} are both named {wp.name!r}; "
                "each part needs its own name"
            )
        seen[wp.name] = given
    return workpieces


def run_demo(
    *,
    seed: int = 0,
    parts: tuple[str, ...] = SHIPPED_WORKPIECES,
    machine: VirtualMachine | None = None,
    grid_mm: float = 0.5,
    eta_sweep: bool = True,
    step: Callable[[str], None] | None = None,
    process: ProcessModel | str | None = "default",
    trials: int = DEMO_TRIALS,
    tolerance: ToleranceLimits | str | None = None,
    paper_method: bool = True,
    executor: Any = None,
    workers: int | None = None,
) -> DemoResult:
    """Run the demo.

    Parameters
    ----------
    seed : int
        Seeds the hidden poses, every sensor's noise, the initial maps, the further
        traditional alignments and the process model.
    parts : tuple of str
        Workpieces (shipped names or paths).
    machine : VirtualMachine, optional
        The virtual machine (default: the paper's camera, a 1 mm probe tip, Table 5).
    grid_mm : float
        Dwell and simulation grid spacing, mm.
    eta_sweep : bool
        Also compute a reduced η-against-error sweep on the first part for the report.
    step : callable, optional
        Called with a short label before each long step (progress reporting).
    process : ProcessModel or str, optional
        The process model (:func:`~mrfpos.polishing.process.resolve_process`; "none" or
        None: the paper's simulation, positioning only).
    trials : int
        Its realisations per part.
    tolerance : ToleranceLimits or str, optional
        The tolerance the located poses are judged against (``"paper"``, a tolerance
        JSON, or None: each shipped part's own budget).
    paper_method : bool
        Also locate with the paper's stepwise NSGA-II method and polish with its residual.
    executor, workers
        Where the trials run (:func:`~mrfpos.polishing.executors.get_executor`).
    """
    t0 = time.perf_counter()
    workpieces = load_parts(parts)
    model = resolve_process(process, seed=seed)
    vm = machine or VirtualMachine()
    say = step or (lambda _label: None)
    ex = get_executor(executor, workers=workers)
    rng = np.random.default_rng(seed)
    say("nine-point calibration")
    cal = vm.calibrate(seed=seed)
    removal = default_removal()
    results: dict[str, DemoPart] = {}
    plans = {}
    for k, wp in enumerate(workpieces):
        tol = load_tolerance(tolerance, wp.name)
        g_true = vm.place(wp, rng)
        say(f"{wp.name}: camera, probe, localization")
        run = vm.self_position(wp, g_true, cal.calibration, seed=seed * 1000 + k + 1, tolerance=tol)
        paper_run = None
        if paper_method:
            say(f"{wp.name}: the paper's stepwise NSGA-II localization")
            paper_run = vm.relocate(run, method="paper", tolerance=tol)
        say(f"{wp.name}: dwell plan and polishing in {trials} process trials")
        plan = part_plan(wp, model, grid_mm=grid_mm, seed=seed * 1000 + k, removal=removal)
        plans[wp.name] = plan
        alignment = manual_alignment_model(wp)
        n = trial_count(model, trials)
        # further manual alignments: their own stream, so the hidden poses do not depend
        # on the number of trials
        more = alignment.sample(np.random.default_rng([seed, k, 1]), n - 1).reshape(-1, 6)
        trad = np.vstack([g_true[None], more])
        poses: dict[str, Any] = {"traditional": trad, "self_positioning": run.error}
        if paper_run is not None:
            poses["self_positioning_paper"] = paper_run.error
        poses["at_2sigma"] = K_SIGMA * run.localization.std
        ts = simulate_trials(plan, poses, process=model, trials=n, executor=ex)
        assert isinstance(ts, dict)
        at = ts.pop("at_2sigma")
        loc = run.localization
        verdict = judge(
            loc.std,
            tol,
            predicted_eta=float(np.mean(at.eta)),
            eta_source=f"the part's map polished with every DOF at +{K_SIGMA:g}σ at once "
            f"({at.process}, {at.trials} trials)",
            fit_consistent=None if loc.verdict is None else loc.verdict.fit_consistent,
            vision_warnings=run.vision.warnings,
            vision_notes=run.vision.covered,
            cross_checks=loc.cross_checks,
            capture_reason=(loc.capture or {}).get("reason"),
            capture_checked=loc.capture is not None,
        )
        results[wp.name] = DemoPart(
            name=wp.name,
            run=run,
            paper_run=paper_run,
            normal_error_residual=normal_error(wp, run.error, grid_mm=grid_mm),
            normal_error_traditional=normal_error(wp, g_true, grid_mm=grid_mm),
            polishing=ts,
            verdict=verdict,
            alignment_model=alignment,
            setup=setup_comparison(
                wp,
                probe_points_mm=run.plan.centres_m,
                times=SelfPositioningTimes(
                    vision_compute_s=run.seconds["vision_s"],
                    localization_compute_s=run.seconds["localization_s"],
                ),
            ),
        )
    sweep = None
    if eta_sweep and results:
        first = next(iter(results.values()))
        say(f"{first.name}: η against each DOF's error")
        sweep = tolerance_analysis(
            first.run.workpiece,
            plan=plans[first.name],
            sweeps=_DEMO_SWEEPS,
            process=model,
            trials=max(1, min(trials, 4)),
            budget=False,
            executor=ex,
        )
    return DemoResult(seed, cal, results, sweep, time.perf_counter() - t0, vm, model, trials)
