"""Benchmarks of the process model (issue 12); writes the ``process`` section of RESULTS.md.

Targets:

1. ``tolerance`` on the 100 mm flat with the process model and 20 trials per case:
   ≤ 60 s on 2 cores; the trials on local processes and on a Dask cluster, with the
   speed-up against one process measured in the same run (the anchor);
2. the demo's default run (``mrfpos demo``) ≲ 2 min, its convergence ratios inside
   ±30 % of Tables 8–9 and its gains within +15…+80 % (the calibration);
3. the floor each process source leaves alone, and the paper's Figs. 4 and 6 with
   positioning only, for ``docs/polishing.md``.
"""

# ruff: noqa: E402  (the BLAS thread count must be set before numpy is imported)
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import math
import time

import numpy as np

from _common import table, write_section
from mrfpos.geometry.workpiece import load_workpiece
from mrfpos.polishing import (
    ProcessModel,
    default_removal,
    default_surface_map,
    plan_polishing,
    realize,
    simulate,
    tolerance,
)
from mrfpos.polishing.executors import DaskExecutor, ProcessExecutor
from mrfpos.polishing.plan import plan_options_for
from mrfpos.polishing.process import SOURCES
from mrfpos.sim.demo import PAPER_TABLES_8_9, run_demo

TRIALS = 20


def _tolerance_timing() -> tuple[str, dict]:
    wp = load_workpiece("flat")
    model = ProcessModel()
    opts = plan_options_for(model, {"spacing_mm": 0.5})
    t0 = time.perf_counter()
    plan = plan_polishing(default_surface_map(), default_removal(), workpiece=wp, **opts)
    t_plan = time.perf_counter() - t0
    runs = {}
    for label, ex in (("2 local processes", ProcessExecutor(2)), ("1 process (anchor)", None)):
        t = time.perf_counter()
        r = tolerance(wp, plan=plan, process=model, trials=TRIALS, executor=ex or "serial")
        runs[label] = (time.perf_counter() - t + t_plan, r)
    try:
        from distributed import Client, LocalCluster

        with (
            LocalCluster(n_workers=2, threads_per_worker=1, processes=True) as cluster,
            Client(cluster) as client,
        ):
            t = time.perf_counter()
            r = tolerance(
                wp, plan=plan, process=model, trials=TRIALS, executor=DaskExecutor(client=client)
            )
            runs["Dask LocalCluster, 2 workers"] = (time.perf_counter() - t + t_plan, r)
    except ImportError:  # pragma: no cover - the dev extra installs it
        pass
    anchor = runs["1 process (anchor)"][0]
    rows = []
    for label, (sec, r) in runs.items():
        rows.append(
            [
                label,
                f"{sec:.1f}",
                f"{anchor / sec:.2f}×",
                "pass" if sec <= 60 else "FAIL",
                f"{r.budget.eta:.3f}" if r.budget else "—",
            ]
        )
    r = runs["2 local processes"][1]
    n_cases = sum(len(s.errors) for s in r.dofs.values()) + 1
    head = (
        f"100 mm flat, default map, 0.5 mm grid, default process model, {TRIALS} trials × "
        f"{n_cases} cases (+ the budget's verification), dwell plan {t_plan:.1f} s included. "
        "Target ≤ 60 s on 2 cores; speed-up against one process in the same run.\n\n"
    )
    body = head + table(["executor", "time (s)", "speed-up", "≤ 60 s", "budget η"], rows)
    d = r.to_dict()
    facts = {
        "budget": d["budget"],
        "budget_eta": d["budget_eta"],
        "combined_eta": d["combined"]["eta"],
        "x_0.4": float(np.interp(0.4, r.dofs["x"].errors, r.dofs["x"].eta)),
        "normal_0.02": float(r.dofs["normal"].eta[list(r.dofs["normal"].errors).index(0.02)]),
        "ideal": d["ideal"],
    }
    return body, facts


def _floors() -> str:
    wp = load_workpiece("flat")
    model = ProcessModel()
    plan = plan_polishing(
        default_surface_map(rms_nm=16.0),
        default_removal(),
        workpiece=wp,
        **plan_options_for(model, {"spacing_mm": 0.5}),
    )
    rows = [["none (positioning only)", f"{plan.ideal[0]:.2f}", ""]]
    for s in (*SOURCES, "all"):
        m = model if s == "all" else model.without(*(o for o in SOURCES if o != s))
        v = [realize(m, plan, k).ideal_stats[0] for k in range(4)]
        rows.append([s, f"{np.mean(v):.2f}", f"{np.std(v):.2f}"])
    return (
        f"The floor each source leaves alone: 100 mm flat, default map at 16 nm RMS "
        f"({plan.before[0]:.2f} nm in the clear aperture), 0.5 mm grid, 4 trials.\n\n"
        + table(["source alone", "RMS at the nominal pose (nm)", "spread"], rows)
    )


def _figures() -> str:
    plan = plan_polishing(default_surface_map(), default_removal(), workpiece="flat")
    m = default_surface_map()
    half = plan_polishing(m.with_heights(0.5 * m.height_nm), default_removal(), workpiece="flat")
    tilt = math.degrees(math.atan(0.020 / 50.0))
    cases = [
        ("3c ideal residual (nm)", "0.9", f"{plan.ideal[0]:.2f}"),
        ("4c X = 0.4 mm", "66.95 %", simulate(plan, g_error=[0.4, 0, 0, 0, 0, 0]).eta),
        ("4f C = 10°, part turned", "—", simulate(plan, g_error=[0, 0, 0, 0, 0, 10]).eta),
        (
            "4f C = 10°, spot turned (eq. 5)",
            "87.10 %",
            simulate(plan, g_error=[0, 0, 0, 0, 0, 10], c_mode="spot").eta,
        ),
        ("6c uniform +20 µm", "68.99 %", simulate(plan, normal_offset_mm=0.02).eta),
        (
            "6c tilt with 20 µm max normal error",
            "68.99 %",
            simulate(plan, g_error=[0, 0, 0, tilt, 0, 0]).eta,
        ),
        ("6c uniform +10 µm", "68.99 %", simulate(plan, normal_offset_mm=0.01).eta),
        (
            "6c uniform +20 µm, map at half amplitude",
            "68.99 %",
            simulate(half, normal_offset_mm=0.02).eta,
        ),
    ]
    rows = [[c, p, v if isinstance(v, str) else f"{100 * v:.1f} %"] for c, p, v in cases]
    return "Positioning only (the paper's simulation), default map, 0.5 mm grid.\n\n" + table(
        ["figure, case", "paper", "ours"], rows
    )


def _demo() -> str:
    t = time.perf_counter()
    result = run_demo()
    sec = time.perf_counter() - t
    rows = []
    for name, part in result.parts.items():
        for key, ts in part.polishing.items():
            s = ts.summary()
            paper = PAPER_TABLES_8_9.get(name, {}).get(
                "traditional" if key == "traditional" else "self_positioning"
            )
            ok = ""
            if paper is not None:
                lo, hi = 0.7 * paper["rms_ratio"], 1.3 * paper["rms_ratio"]
                ok = "yes" if lo <= s["rms_ratio"] <= hi else "NO"
            rows.append(
                [
                    name,
                    key,
                    f"{s['rms_before_nm']:.1f} → {s['rms_after_nm']:.2f} "
                    f"± {s['rms_after_nm_std']:.2f}",
                    f"{s['rms_ratio']:.2f} ± {s['rms_ratio_std']:.2f}",
                    "—" if paper is None else f"{paper['rms_ratio']}",
                    ok,
                    "" if key == "traditional" else f"{100 * part.gain(key):+.1f} %",
                ]
            )
    return (
        f"`mrfpos demo` default run (seed 0, {result.trials} trials per part): **{sec:.0f} s** "
        "(target ≲ 2 min; the same machine's load decides much of it).\n\n"
        + table(["part", "alignment", "RMS (nm)", "ratio", "paper", "±30 %", "gain"], rows)
    )


def main() -> None:
    tol, facts = _tolerance_timing()
    body = "\n\n".join(
        [
            "### Tolerance with the process model\n\n" + tol,
            "With the process model on this flat: Table 2's combined error η = "
            f"{100 * facts['combined_eta']:.1f} %, X = 0.4 mm η = {100 * facts['x_0.4']:.1f} %, "
            f"a uniform +20 µm η = {100 * facts['normal_0.02']:.1f} %; the budget "
            + ", ".join(f"{k.upper()} {v:.4g}" for k, v in facts["budget"].items())
            + f" (η {100 * facts['budget_eta']:.1f} %).",
            "### Demo\n\n" + _demo(),
            "### Process floor by source\n\n" + _floors(),
            "### Figs. 4 and 6\n\n" + _figures(),
        ]
    )
    write_section("process", body)
    print(body)


if __name__ == "__main__":
    main()
