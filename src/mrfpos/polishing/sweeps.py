"""Tolerance analysis (paper §2.2–2.3): η against each DOF's error, thresholds at 80 %,
and a budget of limits that holds η ≥ 80 % with every DOF at its limit at once.

One dwell plan is made for the nominal pose; every swept error is a case
(:class:`~mrfpos.polishing.trials.Case`) polished with that error. With a process
model (:mod:`mrfpos.polishing.process`) each case is polished in ``trials``
realisations of the process errors, and η = RMS_ideal / RMS_actual is formed within
each realisation (both with the same process errors); the sweeps report η's mean and
spread over the trials. The cases run in the trials through the one driver,
:func:`~mrfpos.polishing.trials.run_cases`, on an executor
(:mod:`mrfpos.polishing.executors`): local processes by default, a Dask cluster on
request.

The sweeps are the paper's:

- flat (§2.2–2.3): X and Y 0.1, 0.5, 1, 1.5 mm each ±10 %; C 1°, 5°, 10° ±10 % and
  20° ±5 %; a uniform normal (depth) error 10–70 µm, deeper and shallower; and,
  for a flat, the A and B tilts of Table 2 (they tilt the depth across the part);
- curved parts: X, Y, Z, A, B at Table 2's magnitudes (their effect is mostly
  normal), C and the uniform normal error as for the flat.

A DOF's threshold is where the mean η first falls to 0.8, interpolated linearly
between the swept errors (η = 1 at zero error); ``None`` when the sweep never reaches
it. ``c_mode="spot"`` turns only the spot about each dwell point for a C error (the
paper's eq. 5) instead of the part about its origin.

The budget (:func:`tolerance_budget`)
------------------------------------
The paper's criterion (§2.3, Table 2's combined case): one limit per DOF such that
all six at their limits at once still give η ≥ 80 %. The rule:

1. *Sensitivity.* To second order a small error e_k adds variance c_k e_k² to the
   residual (RMS_actual² = RMS_ideal² + Σ c_k e_k²). c_k is the largest added variance
   per squared error over the sweep's errors with η ≥ 0.8 (either sign): the quadratic
   model where it holds, on the safe side where the loss grows more slowly; on a plane
   Z is the uniform normal error (n = z).
2. *Allocation.* η ≥ 0.8 allows V = RMS_ideal² (1/0.8² − 1) in all. Each DOF gets
   the share ``w_k / Σ w`` of V (equal η loss per DOF by default; weights say how
   hard a DOF is to achieve), e_k = √(share_k V / c_k), no larger than the sweep's
   largest error (beyond it the model is not known); what a capped DOF leaves is
   shared among the others.
3. *Verification.* All six at +limit (Table 2's convention) and at the signs that
   make the normal contour error largest are polished in every trial; the budget's
   η is the smaller mean. If it is below 0.8 (or above 0.82), the limits are scaled
   together by √(V / V_measured) and verified again (six rounds at most; the last
   passing set is kept).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
from ..geometry.contour import TABLE2_COMBINED, TABLE2_MAGNITUDES, normal_error
from ..geometry.pose import DOF_NAMES
from ..geometry.workpiece import Workpiece, load_workpiece
from ..surface.map import SurfaceMap
from .defaults import default_surface_map
from .executors import Executor, get_executor
from .plan import PolishingPlan, plan_options_for, plan_polishing
from .pose_removal import C_MODES
from .process import ProcessModel, resolve_process
from .removal import RemovalFunction
from .trials import Case, run_cases, trial_count

__all__ = [
    "BUDGET_ETA_MAX",
    "DOF_INDEX",
    "ETA_THRESHOLD",
    "PAPER_C_DEG",
    "PAPER_ETA",
    "PAPER_NORMAL_MM",
    "PAPER_X_MM",
    "Budget",
    "DofSweep",
    "ToleranceResult",
    "default_sweeps",
    "eta_threshold",
    "sensitivities",
    "tolerance",
    "tolerance_budget",
]

Array = NDArray[np.float64]

#: The relative convergence a positioning error may cost at most (paper §2).
ETA_THRESHOLD = 0.8
DOF_INDEX = {"x": 0, "y": 1, "z": 2, "a": 3, "b": 4, "c": 5}
UNITS = {"x": "mm", "y": "mm", "z": "mm", "a": "deg", "b": "deg", "c": "deg", "normal": "mm"}


def _groups(bases: tuple[float, ...], rel: tuple[float, ...]) -> tuple[float, ...]:
    out: list[float] = []
    for b, r in zip(bases, rel, strict=True):
        out += [round(b * (1 - r), 6), b, round(b * (1 + r), 6)]
    return tuple(out)


#: §2.2: X (and Y) errors, 0.1, 0.5, 1 and 1.5 mm each ±10 %, mm.
PAPER_X_MM = _groups((0.1, 0.5, 1.0, 1.5), (0.1, 0.1, 0.1, 0.1))
#: §2.2: C errors, 1°, 5°, 10° ±10 % and 20° ±5 %, deg.
PAPER_C_DEG = _groups((1.0, 5.0, 10.0, 20.0), (0.1, 0.1, 0.1, 0.05))
#: §2.3, Fig. 6: uniform normal errors 10–70 µm, both signs, mm.
PAPER_NORMAL_MM = (
    -0.07,
    -0.06,
    -0.05,
    -0.04,
    -0.03,
    -0.02,
    -0.01,
    0.01,
    0.02,
    0.03,
    0.04,
    0.05,
    0.06,
    0.07,
)
#: The paper's η values (§2.2–2.3), for the docs and reports.
PAPER_ETA = {
    "ideal_rms_nm": 0.9,
    "x_0.4mm": 0.6695,
    "c_10deg": 0.8710,
    "normal_0.02mm": 0.6899,
}


def default_sweeps(workpiece: Workpiece) -> dict[str, tuple[float, ...]]:
    """The paper's sweeps for this part (see the module notes)."""
    if workpiece.surface.kind == "plane":
        return {
            "x": PAPER_X_MM,
            "y": PAPER_X_MM,
            "c": PAPER_C_DEG,
            "normal": PAPER_NORMAL_MM,
            "a": TABLE2_MAGNITUDES["a"],
            "b": TABLE2_MAGNITUDES["b"],
        }
    return {
        "x": TABLE2_MAGNITUDES["x"],
        "y": TABLE2_MAGNITUDES["y"],
        "z": TABLE2_MAGNITUDES["z"],
        "a": TABLE2_MAGNITUDES["a"],
        "b": TABLE2_MAGNITUDES["b"],
        "c": PAPER_C_DEG,
        "normal": PAPER_NORMAL_MM,
    }


def _cases(sweeps: Mapping[str, Sequence[float]], c_mode: str) -> list[Case]:
    cases = []
    for dof, values in sweeps.items():
        if dof not in UNITS:
            raise InputError(f"tolerance: unknown DOF {dof!r} (x, y, z, a, b, c, normal)")
        for v in values:
            v = float(v)
            if not np.isfinite(v):
                raise InputError(f"tolerance: {dof}: error values must be finite")
            g = [0.0] * 6
            if dof == "normal":
                cases.append(Case(dof, v, tuple(g), v, c_mode))
            else:
                g[DOF_INDEX[dof]] = v
                cases.append(Case(dof, v, tuple(g), 0.0, c_mode))
    return cases


def eta_threshold(errors: ArrayLike, eta: ArrayLike, level: float = ETA_THRESHOLD) -> float | None:
    """Smallest error magnitude at which η falls to ``level``, interpolated.

    Parameters
    ----------
    errors : (n,) array_like
        Swept errors of one sign (their magnitudes are used).
    eta : (n,) array_like
        η at each error.

    Returns
    -------
    float or None
        The magnitude where the piecewise-linear curve through (0, 1) and the
        sorted points first drops to ``level``; None if it never does.
    """
    e = np.abs(np.asarray(errors, dtype=float))
    h = np.asarray(eta, dtype=float)
    order = np.argsort(e, kind="stable")
    e = np.concatenate([[0.0], e[order]])
    h = np.concatenate([[1.0], h[order]])
    below = np.flatnonzero(h < level)
    if below.size == 0:
        return None
    i = int(below[0])
    e0, e1, h0, h1 = e[i - 1], e[i], h[i - 1], h[i]
    if h0 == h1:
        return float(e1)
    return float(e0 + (level - h0) * (e1 - e0) / (h1 - h0))


@dataclass(frozen=True)
class DofSweep:
    """η against one DOF's error (the mean over the trials, and its spread).

    Attributes
    ----------
    dof, unit : str
    errors : (n,) ndarray
    eta : (n,) ndarray
        Mean η over the trials.
    rms_after_nm, pv_after_nm : (n,) ndarray
        Mean residual over the trials, nm.
    threshold : float or None
        Magnitude at which η falls to 0.8 (the binding sign for signed sweeps).
    threshold_positive, threshold_negative : float or None
        Per sign (None when the sweep has no values of that sign or never falls).
    eta_std : (n,) ndarray
        Standard deviation of η over the trials (0 for one trial).
    added_variance_nm2 : (n,) ndarray
        Mean over the trials of RMS_actual² − RMS_ideal², nm².
    """

    dof: str
    unit: str
    errors: Array
    eta: Array
    rms_after_nm: Array
    pv_after_nm: Array
    threshold: float | None
    threshold_positive: float | None = None
    threshold_negative: float | None = None
    eta_std: Array | None = None
    added_variance_nm2: Array | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "unit": self.unit,
            "errors": self.errors.tolist(),
            "eta": self.eta.tolist(),
            "threshold": self.threshold,
            "rms_after_nm": self.rms_after_nm.tolist(),
            "pv_after_nm": self.pv_after_nm.tolist(),
        }
        if self.eta_std is not None:
            out["eta_std"] = self.eta_std.tolist()
        if np.any(self.errors < 0):
            out["threshold_positive"] = self.threshold_positive
            out["threshold_negative"] = self.threshold_negative
        return out


def _sweep(dof: str, errors: Array, eta: Array, rms: Array, pv: Array, **extra: Any) -> DofSweep:
    pos, neg = errors > 0, errors < 0
    tp = eta_threshold(errors[pos], eta[pos]) if pos.any() else None
    tn = eta_threshold(errors[neg], eta[neg]) if neg.any() else None
    both = [t for t in (tp, tn) if t is not None]
    return DofSweep(
        dof, UNITS[dof], errors, eta, rms, pv, min(both) if both else None, tp, tn, **extra
    )


# -- the budget --------------------------------------------------------------------------------


#: The budget's verified η is kept at most this far above the 0.8 criterion.
BUDGET_ETA_MAX = 0.82
#: Verification rounds of the budget at most.
MAX_ROUNDS = 6


def sensitivities(
    dofs: Mapping[str, DofSweep], workpiece: Workpiece, *, eta_min: float = ETA_THRESHOLD
) -> dict[str, float]:
    """c_k of each DOF: added residual variance per squared error, nm² per mm² or deg².

    The largest ``added_variance_nm2 / e²`` over the sweep's errors with η ≥ ``eta_min``
    (the smallest error when none is), either sign: the quadratic model where it holds,
    and on the safe side where the loss grows slower than e² (a C error on a map of
    mostly rotationally symmetric error). On a plane the Z sensitivity is the normal
    sweep's (a Z error there is a uniform depth error).
    """
    out: dict[str, float] = {}
    for dof in DOF_NAMES:
        sw = dofs.get(dof)
        if sw is None and dof == "z" and workpiece.surface.kind == "plane":
            sw = dofs.get("normal")
        if sw is None or sw.added_variance_nm2 is None:
            continue
        best = 0.0
        for sign in (1.0, -1.0):
            sel = np.sign(sw.errors) == sign
            if not sel.any():
                continue
            e, v, h = np.abs(sw.errors[sel]), sw.added_variance_nm2[sel], sw.eta[sel]
            keep = (h >= eta_min) & (e > 0)
            if not keep.any():
                keep = e == e[e > 0].min()
            best = max(best, float(np.max(v[keep] / e[keep] ** 2)))
        out[dof] = max(best, 0.0)
    return out


def _allocate(
    c: Mapping[str, float],
    caps: Mapping[str, float],
    allowed: float,
    weights: Mapping[str, float],
) -> dict[str, float]:
    """Limits e_k with c_k e_k² = share_k · allowed, capped, the leftover re-shared."""
    limits: dict[str, float] = {}
    free = [d for d in DOF_NAMES]
    budget = allowed
    while free:
        w = sum(weights[d] for d in free)
        capped = []
        for d in free:
            share = budget * weights[d] / w
            e = math.sqrt(share / c[d]) if c[d] > 0 else math.inf
            if e >= caps[d]:
                capped.append(d)
        if not capped:
            for d in free:
                limits[d] = math.sqrt(budget * weights[d] / w / c[d])
            break
        for d in capped:
            limits[d] = caps[d]
            budget -= c[d] * caps[d] ** 2
            free.remove(d)
        budget = max(budget, 0.0)
    return {d: limits[d] for d in DOF_NAMES}


def _sign_cases(workpiece: Workpiece, limits: Array, grid_mm: float, tool_axis: str) -> Array:
    """Table 2's all-positive case, and the signs with the largest normal contour error."""
    worst, worst_rms = None, -1.0
    for signs in itertools.product((1.0, -1.0), repeat=5):
        g = limits * np.array((1.0, *signs))
        ne = normal_error(workpiece, g, grid_mm=grid_mm, tool_axis=tool_axis)  # type: ignore[arg-type]
        if ne.rms_um > worst_rms + 1e-12:
            worst, worst_rms = g, ne.rms_um
    poses = [limits.copy()]
    if worst is not None and not np.allclose(worst, limits):
        poses.append(worst)
    return np.array(poses)


@dataclass(frozen=True)
class Budget:
    """One limit per DOF such that all at their limits at once keep η ≥ 0.8.

    Attributes
    ----------
    limits : dict
        x, y, z (mm), a, b, c (deg).
    eta : float
        Mean η over the trials with every DOF at its limit (the worse of the verified
        sign cases).
    eta_std : float
        Its standard deviation over the trials.
    sensitivity : dict
        c_k, nm² per mm² or deg² (:func:`sensitivities`).
    weights : dict
        The allocation weights.
    cases : list of (6,) lists
        The verified poses.
    case_eta : list of float
        Mean η of each verified pose.
    rounds : int
        Verification rounds run.
    rms_ideal_nm : float
        The mean ideal residual the budget was set against, nm.
    """

    limits: dict[str, float]
    eta: float
    eta_std: float
    sensitivity: dict[str, float]
    weights: dict[str, float]
    cases: list[list[float]]
    case_eta: list[float]
    rounds: int
    rms_ideal_nm: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "limits": dict(self.limits),
            "eta": self.eta,
            "eta_std": self.eta_std,
            "sensitivity_nm2": dict(self.sensitivity),
            "weights": dict(self.weights),
            "cases": self.cases,
            "case_eta": self.case_eta,
            "rounds": self.rounds,
            "rms_ideal_nm": self.rms_ideal_nm,
            "rule": "equal share of the allowed added variance per DOF (weighted), "
            "verified with all six at their limits at once",
        }


def tolerance_budget(
    plan: PolishingPlan,
    dofs: Mapping[str, DofSweep],
    *,
    model: ProcessModel,
    trials: int,
    executor: Executor | str | None = None,
    rms_ideal_nm: float,
    weights: Mapping[str, float] | None = None,
    dwells: Mapping[int, Array] | None = None,
    progress: bool = False,
) -> Budget | None:
    """The budget of the module notes from the sweeps (None when a DOF was not swept).

    Parameters
    ----------
    plan : PolishingPlan
    dofs : mapping of str to DofSweep
        The sweeps (with ``added_variance_nm2``).
    model, trials, executor
        As the sweeps ran (the verification polishes in the same trials).
    rms_ideal_nm : float
        Mean ideal residual over the trials, nm.
    weights : mapping, optional
        Allocation weight per DOF (default 1 each).
    dwells : mapping, optional
        The trials' re-planned dwell maps from the sweeps.
    """
    wp = plan.workpiece
    c = sensitivities(dofs, wp)
    if set(c) != set(DOF_NAMES):
        return None
    w = {d: 1.0 for d in DOF_NAMES}
    if weights is not None:
        for d, v in weights.items():
            if d not in w or not (np.isfinite(v) and v > 0):
                raise InputError(f"budget weights: {d}: expected a DOF with a weight > 0")
            w[d] = float(v)
    caps = {}
    for d in DOF_NAMES:
        sw = dofs.get(d) or dofs["normal"]
        caps[d] = float(np.max(np.abs(sw.errors)))
    allowed = rms_ideal_nm**2 * (1.0 / ETA_THRESHOLD**2 - 1.0)
    lim = _allocate(c, caps, allowed, w)
    best: tuple[dict[str, float], float, float, Array, Array] | None = None
    grid_mm = max(plan.grid.spacing_mm, 1.0)
    rounds = 0
    for rounds in range(1, MAX_ROUNDS + 1):
        vec = np.array([lim[d] for d in DOF_NAMES])
        poses = _sign_cases(wp, vec, grid_mm, plan.tool_axis)
        cases = [Case("budget", 0.0, tuple(map(float, g))) for g in poses]
        st = run_cases(
            plan,
            cases,
            model=model,
            trials=trials,
            executor=executor,
            progress=progress,
            label=f"budget, round {rounds}",
            dwells=dwells,
        )
        dwells = st.dwells
        eta = st.eta()  # (trials, cases)
        mean = eta.mean(axis=0)
        k = int(np.argmin(mean))
        e, s = float(mean[k]), float(eta[:, k].std())
        if e >= ETA_THRESHOLD and (best is None or e < best[1]):
            best = (dict(lim), e, s, poses, mean)
        if ETA_THRESHOLD <= e <= BUDGET_ETA_MAX:
            break
        ri2 = float(np.mean(st.ideal[:, 0] ** 2))
        measured = ri2 * (1.0 / max(e, 1e-6) ** 2 - 1.0)
        scale = math.sqrt(allowed / measured) if measured > 0 else 2.0
        scale = min(max(scale * (0.99 if e < ETA_THRESHOLD else 1.0), 0.2), 3.0)
        lim = {d: min(v * scale, caps[d]) for d, v in lim.items()}
    if best is None:
        return None
    limits, e, s, poses, mean = best
    return Budget(
        limits=limits,
        eta=e,
        eta_std=s,
        sensitivity=c,
        weights=w,
        cases=poses.tolist(),
        case_eta=mean.tolist(),
        rounds=rounds,
        rms_ideal_nm=float(rms_ideal_nm),
    )


# -- the analysis ------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ToleranceResult:
    """A tolerance analysis: the ideal polish, η per DOF, thresholds, combined case, budget.

    Attributes
    ----------
    workpiece : str
    ideal : dict
        rms_before_nm, rms_after_nm, pv_before_nm, pv_after_nm of the nominal pose
        (after: the mean over the trials).
    dofs : dict of str to DofSweep
    combined_error : (6,) ndarray
    combined_eta : float
        Mean η of the combined case (Table 2's).
    plan : PolishingPlan
    seconds : float
        Wall time of the whole analysis.
    executor : str
    process : ProcessModel
    trials : int
    c_mode : str
    combined_eta_std : float
    budget : Budget or None
    ideal_rms_std_nm : float
        Standard deviation of the ideal residual over the trials, nm.
    """

    workpiece: str
    ideal: dict[str, float]
    dofs: dict[str, DofSweep]
    combined_error: Array
    combined_eta: float
    plan: PolishingPlan = field(repr=False)
    seconds: float = 0.0
    executor: str = ""
    process: ProcessModel = field(default_factory=ProcessModel.none)
    trials: int = 1
    c_mode: str = "part"
    combined_eta_std: float = 0.0
    budget: Budget | None = None
    ideal_rms_std_nm: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """The contract's tolerance JSON (plus a few descriptive keys)."""
        out: dict[str, Any] = {
            "workpiece": self.workpiece,
            "ideal": dict(self.ideal),
            "ideal_rms_std_nm": self.ideal_rms_std_nm,
            "dofs": {k: v.to_dict() for k, v in self.dofs.items()},
            "combined": {
                "error": self.combined_error.tolist(),
                "eta": self.combined_eta,
                "eta_std": self.combined_eta_std,
            },
            "budget": None if self.budget is None else dict(self.budget.limits),
            "budget_eta": None if self.budget is None else self.budget.eta,
            "budget_detail": None if self.budget is None else self.budget.to_dict(),
            "eta_level": ETA_THRESHOLD,
            "process": self.process.to_dict(),
            "process_enabled": self.process.enabled,
            "trials": self.trials,
            "c_mode": self.c_mode,
            "plan": self.plan.summary(),
            "seconds": self.seconds,
            "executor": self.executor,
        }
        return out


def tolerance(
    workpiece: Workpiece | str = "flat",
    surface_map: SurfaceMap | None = None,
    removal: RemovalFunction | None = None,
    *,
    sweeps: dict[str, tuple[float, ...]] | None = None,
    combined: ArrayLike | None = TABLE2_COMBINED,
    process: ProcessModel | str | None = None,
    trials: int = 1,
    c_mode: str = "part",
    budget: bool = True,
    budget_weights: Mapping[str, float] | None = None,
    executor: Executor | str | None = None,
    workers: int | None = None,
    progress: bool = False,
    plan: PolishingPlan | None = None,
    **plan_options: Any,
) -> ToleranceResult:
    """Sweep each DOF's positioning error; η, the 80 % thresholds and the budget.

    Parameters
    ----------
    workpiece : Workpiece or str
        The part (default the paper's 100 mm flat).
    surface_map : SurfaceMap, optional
        Initial error (default :func:`~mrfpos.polishing.defaults.default_surface_map`
        on the part's aperture).
    removal : RemovalFunction, optional
        Default: the MRF spot at 0.25 mm.
    sweeps : dict of str to sequence of float, optional
        Errors per DOF (x, y, z, a, b, c in mm/deg; ``normal`` a uniform depth
        error in mm). Default :func:`default_sweeps`.
    combined : (6,) array_like or None
        The combined case (default Table 2's); None to skip it.
    process : ProcessModel, str or path, optional
        The process errors besides position
        (:func:`~mrfpos.polishing.process.resolve_process`: a model, a name or a file);
        None: none (the paper's simulation, one trial).
    trials : int
        Realisations of the process model per case (1 without a model).
    c_mode : {"part", "spot"}
        How a C error acts (``"spot"``: the paper's eq. 5).
    budget : bool
        Also compute the budget (:func:`tolerance_budget`; needs every DOF swept).
    budget_weights : mapping, optional
        Allocation weights of the budget (default equal).
    executor : Executor or str, optional
        "local" (default, processes), "serial", or a Dask scheduler address.
    workers : int, optional
        Local processes (default: all CPUs).
    progress : bool
        Show a progress bar on stderr.
    plan : PolishingPlan, optional
        Reuse a plan (then ``surface_map``, ``removal`` and ``plan_options`` are
        ignored).
    **plan_options
        Passed to :func:`~mrfpos.polishing.plan.plan_polishing`. With a process
        model whose machine has a feed limit, the plan gets it too
        (``max_feed_mm_min``) unless given.

    Returns
    -------
    ToleranceResult
    """
    t0 = time.perf_counter()
    model = resolve_process(process)
    trials = trial_count(model, trials)
    if c_mode not in C_MODES:
        raise InputError(f"c_mode: expected 'part' or 'spot', got {c_mode!r}")
    wp = load_workpiece(workpiece) if plan is None else plan.workpiece
    if plan is None:
        if surface_map is None:
            pixel = float(plan_options.get("spacing_mm", 0.5)) / int(
                plan_options.get("oversample", 1)
            )
            surface_map = default_surface_map(diameter_mm=wp.aperture_mm, pixel_mm=pixel)
        plan_options = plan_options_for(model, plan_options)
        plan = plan_polishing(surface_map, removal, workpiece=wp, **plan_options)
    sw = default_sweeps(wp) if sweeps is None else {k: tuple(v) for k, v in sweeps.items()}
    cases = _cases(sw, c_mode)
    if combined is not None:
        gc = np.asarray(combined, dtype=float)
        if gc.shape != (6,):
            raise InputError(f"tolerance: combined error must have 6 values, got {gc.shape}")
        cases.append(Case("combined", 0.0, tuple(float(v) for v in gc), 0.0, c_mode))
    ex = get_executor(executor, workers=workers)
    st = run_cases(
        plan, cases, model=model, trials=trials, executor=ex, progress=progress, label="tolerance"
    )
    eta, added = st.eta(), st.added_variance()
    rb, pb = plan.before
    ri = float(st.ideal[:, 0].mean())
    dofs: dict[str, DofSweep] = {}
    combined_eta = combined_std = float("nan")
    for dof in dict.fromkeys(c.dof for c in cases):
        idx = [i for i, c in enumerate(cases) if c.dof == dof]
        if dof == "combined":
            combined_eta = float(eta[:, idx[0]].mean())
            combined_std = float(eta[:, idx[0]].std())
            continue
        dofs[dof] = _sweep(
            dof,
            np.array([cases[i].error for i in idx]),
            eta[:, idx].mean(axis=0),
            st.cases[:, idx, 0].mean(axis=0),
            st.cases[:, idx, 1].mean(axis=0),
            eta_std=eta[:, idx].std(axis=0),
            added_variance_nm2=added[:, idx].mean(axis=0),
        )
    bud = None
    if budget:
        bud = tolerance_budget(
            plan,
            dofs,
            model=model,
            trials=trials,
            executor=ex,
            rms_ideal_nm=ri,
            weights=budget_weights,
            dwells=st.dwells,
            progress=progress,
        )
    return ToleranceResult(
        workpiece=wp.name,
        ideal={
            "rms_before_nm": rb,
            "rms_after_nm": ri,
            "pv_before_nm": pb,
            "pv_after_nm": float(st.ideal[:, 1].mean()),
        },
        ideal_rms_std_nm=float(st.ideal[:, 0].std()),
        dofs=dofs,
        combined_error=np.asarray(combined if combined is not None else [np.nan] * 6, float),
        combined_eta=combined_eta,
        plan=plan,
        seconds=time.perf_counter() - t0,
        executor=repr(ex),
        process=model,
        trials=trials,
        c_mode=c_mode,
        combined_eta_std=combined_std,
        budget=bud,
    )
