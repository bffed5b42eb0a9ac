"""Probe: planning, ball-tip compensation and 6-DOF localization (paper §3.3–3.4).

- :mod:`~mrfpos.probe.plan`: where to probe (ring, grid, D-optimal) and the CSV plan;
- :mod:`~mrfpos.probe.compensation`: the ball centre (eqs. 23–24), the paper's
  equidistant polynomial f_r (eqs. 25–27) and the exact foot-point method;
- :mod:`~mrfpos.probe.localize`: :func:`locate`, the paper's stepwise method (stage 1
  least squares, stage 2 NSGA-II) and our joint estimator;
- :mod:`~mrfpos.probe.bounds`: Fisher information, the Cramér–Rao bound, degeneracy;
- :mod:`~mrfpos.probe.noise`: the Table 5 noise model and the §2.3 tolerances;
- :mod:`~mrfpos.probe.limits`: the tolerance in use (a budget, the paper's values) and the
  one verdict (:func:`~mrfpos.probe.limits.judge`);
- :mod:`~mrfpos.probe.model`: measurement models with analytic Jacobians;
- :mod:`~mrfpos.probe.io`: the probe CSV;
- :mod:`~mrfpos.probe.records`: the records read back as written (vision prior, probe
  reading with its sidecar, located pose) and their readers.
"""

from .bounds import CramerRaoBound, Degeneracy, cramer_rao_bound, tolerance_verdict
from .compensation import (
    EquidistantProfile,
    check_tip_radius,
    compensate,
    contact_points,
    fit_equidistant_profile,
)
from .io import read_probe_csv, write_probe_csv
from .limits import ToleranceLimits, Verdict, judge, load_tolerance
from .localize import Localization, locate
from .model import predict_vision
from .noise import PAPER_PROBE_NOISE, PAPER_VISION_STD, TOLERANCES, ProbeNoise
from .plan import ProbePlan, compare_layouts, plan_probe
from .records import (
    LocatedPose,
    ProbeReading,
    VisionPrior,
    read_located,
    read_probe,
    read_vision,
)

__all__ = [
    "PAPER_PROBE_NOISE",
    "PAPER_VISION_STD",
    "TOLERANCES",
    "CramerRaoBound",
    "Degeneracy",
    "EquidistantProfile",
    "Localization",
    "LocatedPose",
    "ProbeNoise",
    "ProbePlan",
    "ProbeReading",
    "ToleranceLimits",
    "Verdict",
    "VisionPrior",
    "check_tip_radius",
    "compare_layouts",
    "compensate",
    "contact_points",
    "cramer_rao_bound",
    "fit_equidistant_profile",
    "judge",
    "load_tolerance",
    "locate",
    "plan_probe",
    "predict_vision",
    "read_located",
    "read_probe",
    "read_probe_csv",
    "read_vision",
    "tolerance_verdict",
    "write_probe_csv",
]
