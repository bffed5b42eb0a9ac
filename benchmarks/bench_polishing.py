"""Benchmarks of the polishing part (issue 4); writes the ``polishing`` section of RESULTS.md.

Targets:

1. dwell for the 100 mm flat on a 0.5 mm grid with the default MRF spot: ≤ 5 s, and
   a residual within 5 % of the bounded least-squares optimum on a small problem
   (``scipy.optimize.lsq_linear``); the comparison with the authors' RIFTA is
   ``bench_dwell.py``'s (the ``dwell`` section);
2. a 1000 × 1000 map with a depth-varying spot: ≤ 3 s;
3. the whole default ``mrfpos tolerance``: ≤ 60 s on 2 cores.

Anchors measured in the same run: one FFT convolution of the same grid (targets 1
and 2), and for target 3 the dwell plan alone and the sweep in one process.
"""

# ruff: noqa: E402  (the BLAS thread count must be set before numpy is imported)
from __future__ import annotations

import os

# one BLAS thread: the dense reference solve is otherwise at the mercy of the machine's load
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from scipy.signal import fftconvolve

from _common import table, timeit, write_section
from mrfpos.geometry import Surface
from mrfpos.polishing import (
    MRFRemoval,
    default_removal,
    default_surface_map,
    plan_polishing,
    solve_apg,
    solve_lbfgsb,
    solve_lsq_linear,
    solve_newton,
    tolerance,
)
from mrfpos.polishing._grid import SimGrid
from mrfpos.polishing.pose_removal import _to_workpiece_frame, removal_map

ROOT = Path(__file__).resolve().parents[1]


def _row(name, sol, ref=None):  # type: ignore[no-untyped-def]
    ratio = "" if ref is None else f"{sol.residual_rms_nm / ref:.3f}"
    return [
        name,
        f"{sol.residual_rms_nm:.4f}",
        ratio,
        f"{sol.total_s:.1f}",
        f"{sol.seconds:.2f}",
        sol.iterations,
    ]


def bench_dwell() -> str:
    m = default_surface_map()
    plan = plan_polishing(m, workpiece="flat", max_iter=1)
    p = plan.problem
    ny, nx = p.grid.shape
    fft_anchor = timeit(lambda: fftconvolve(p.target_nm * 0 + 1, p.kernel, mode="same"), repeat=5)
    runs = [solve_newton(p) for _ in range(3)]
    ours = sorted(runs, key=lambda s: s.seconds)[1]
    apg = solve_apg(p)
    lbfgsb = solve_lbfgsb(p)
    unreg = solve_apg(p, smoothing=0.0, max_iter=1500, tol=0.0)
    big = [
        _row("ours (Newton–CG, default α = 1e-3, β = 1e-5)", ours),
        _row("APG, same objective (the previous default)", apg),
        _row("APG, α = β = 0, 1500 iterations", unreg),
        _row("L-BFGS-B, same objective", lbfgsb),
    ]
    # the small problem: a 12 mm part, 0.5 mm grid, dwell every 1 mm, small spot
    spot = MRFRemoval(wheel_radius_mm=20.0, ribbon_width_mm=6.0)
    sm = default_surface_map(diameter_mm=12.0, pixel_mm=0.5, seed=5)
    sp = plan_polishing(sm, spot, spacing_mm=1.0, oversample=2, max_iter=1).problem
    ref = solve_lsq_linear(sp)
    ref_s = solve_lsq_linear(sp, smoothing=1e-3)
    small = [
        _row("lsq_linear (bvls), the optimum", ref, ref.residual_rms_nm),
        _row("ours (Newton–CG, default)", solve_newton(sp), ref.residual_rms_nm),
        _row(
            "ours, α = β = 0",
            solve_newton(sp, smoothing=0.0, time_weight=0.0),
            ref.residual_rms_nm,
        ),
        _row("lsq_linear with ours' smoothing α = 1e-3", ref_s, ref.residual_rms_nm),
        _row("APG (default objective)", solve_apg(sp), ref.residual_rms_nm),
        _row("L-BFGS-B (default objective)", solve_lbfgsb(sp), ref.residual_rms_nm),
    ]
    head = ["solver", "residual RMS (nm)", "/ optimum", "total dwell (s)", "time (s)", "iter."]
    return (
        f"### Dwell time\n\n100 mm flat, 0.5 mm grid, default map "
        f"({plan.before[0]:.2f} nm RMS in the 95 mm clear aperture), default MRF spot: "
        f"{ny} × {nx} simulation grid, {int(p.dwell_mask.sum())} dwell points. "
        f"Target ≤ 5 s: ours took **{ours.seconds:.2f} s** (median of 3) = "
        f"{ours.seconds / 5:.2f} × target = {ours.seconds / fft_anchor:.0f} FFT convolutions of "
        f"the grid (anchor {1e3 * fft_anchor:.1f} ms).\n\n"
        + table(head, big)
        + f"\n\nSmall problem (12 mm part, {sp.n_objective} clear-aperture pixels, "
        f"{int(sp.dwell_mask.sum())} dwell points), target: within 5 % of the bounded "
        f"least-squares optimum:\n\n"
        + table(head, small)
        + "\n\nThe authors' RIFTA on the same problems: the `dwell` section."
    )


def bench_varying_removal() -> str:
    grid = SimGrid(0.1, 500)  # 1001 × 1001 pixels of 0.1 mm
    r = default_removal()
    X, Y = grid.dwell_grid()
    rng = np.random.default_rng(0)
    disk = np.hypot(X, Y) <= 47.5
    t = np.where(disk, 0.05 + 0.02 * rng.random(X.shape), 0.0)
    # the depth field of a tilt A = 0.01° on the flat (±8.3 µm) plus a 5 µm offset
    depth = 0.25 + 0.005 + Y * np.tan(np.radians(0.01))
    g = np.array([0.05, 0.0, 0.0, 0.01, 0.0, 0.5])

    def run() -> None:
        H = removal_map(t, depth, r, grid)
        _to_workpiece_frame(H, grid, Surface.plane(), g)

    levels = r.levels(float(depth[disk].min()), float(depth[disk].max()), step_mm=0.005)
    k = r.kernel(0.25, 0.1)
    anchor = timeit(lambda: fftconvolve(t, k, mode="same"), repeat=3)
    sec = timeit(run, repeat=3)
    lo, hi = 1e3 * float(depth[disk].min()), 1e3 * float(depth[disk].max())
    return (
        f"### Depth-varying removal on 1001 × 1001\n\n0.1 mm pixels, dwell at every pixel, "
        f"depth {lo:.1f}–{hi:.1f} µm over the part ({levels.size} depth levels of ≤ 5 µm), "
        f"plus the "
        f"transform to the part (x 50 µm, C 0.5°). Target ≤ 3 s: **{sec:.2f} s** = "
        f"{sec / 3:.2f} × target = {sec / anchor:.1f} × one `scipy.signal.fftconvolve` of the "
        f"same grid and spot ({anchor:.2f} s, the anchor)."
    )


def bench_tolerance() -> str:
    exe = Path(sys.executable).with_name("mrfpos")
    cmd = [str(exe), "tolerance", "--json"]
    times = []
    for _ in range(2):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True, cwd=ROOT)
        times.append(time.perf_counter() - t0)
    whole = min(times)
    t0 = time.perf_counter()
    plan = plan_polishing(default_surface_map(), workpiece="flat")
    t_plan = time.perf_counter() - t0
    serial = tolerance(plan=plan, executor="serial")
    local = tolerance(plan=plan)
    n = sum(len(s.errors) for s in serial.dofs.values()) + 1
    rows = [
        ["whole `mrfpos tolerance --json` (default), best of 2", f"{whole:.1f}"],
        ["dwell plan alone (anchor)", f"{t_plan:.2f}"],
        [f"{n} cases, one process (anchor)", f"{serial.seconds:.2f}"],
        [f"{n} cases, {os.cpu_count()} local processes", f"{local.seconds:.2f}"],
    ]
    return (
        f"### Default tolerance analysis\n\nTarget ≤ 60 s on 2 cores: **{whole:.1f} s** = "
        f"{whole / 60:.2f} × target.\n\n" + table(["run", "time (s)"], rows)
    )


def main() -> None:
    body = "\n\n".join([bench_dwell(), bench_varying_removal(), bench_tolerance()])
    note = (
        "Timings on a machine shared with other jobs; ratios to the anchors are measured in "
        "the same run."
    )
    write_section("polishing", note + "\n\n" + body)


if __name__ == "__main__":
    main()
