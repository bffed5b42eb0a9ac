"""Dwell solvers: ours against the dense bounded least-squares optimum, bounds, edges."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import optimize

from mrfpos.errors import InputError
from mrfpos.polishing.dwell import (
    DwellMap,
    DwellObjective,
    _project_total,
    dense_matrix,
    dwell_bounds,
    solve_apg,
    solve_inverse_filter,
    solve_lbfgsb,
    solve_lsq_linear,
    solve_newton,
)
from mrfpos.polishing.plan import plan_polishing


@pytest.fixture(scope="module")
def tiny_problem(small_spot):
    """A 12 mm part on a 0.5 mm grid with dwell every 1 mm: 405 pixels, 249 dwell points."""
    from mrfpos.polishing import default_surface_map

    m = default_surface_map(diameter_mm=12.0, pixel_mm=0.5, seed=5)
    return plan_polishing(m, small_spot, spacing_mm=1.0, oversample=2, max_iter=1).problem


@pytest.fixture(scope="module")
def lsq_refs(tiny_problem):
    """lsq_linear's optima of the tiny problem with and without the smoothness term."""
    return {sm: solve_lsq_linear(tiny_problem, smoothing=sm) for sm in (1e-3, 0.0)}


def test_ours_reaches_the_bounded_least_squares_optimum(tiny_problem, lsq_refs):
    p = tiny_problem
    for smoothing in (1e-3, 0.0):
        ref = lsq_refs[smoothing]
        ours = solve_apg(p, smoothing=smoothing, time_weight=0.0, max_iter=3000, tol=1e-10)
        assert ours.residual_rms_nm <= ref.residual_rms_nm * 1.01
        assert np.all(ours.dwell_s >= 0)
    # the default settings (smoothing and least total dwell) stay within 5 % of the
    # unregularised optimum
    ref0 = lsq_refs[0.0]
    assert solve_apg(p).residual_rms_nm <= 1.05 * ref0.residual_rms_nm
    assert solve_lbfgsb(p).residual_rms_nm <= 1.05 * ref0.residual_rms_nm


def test_inverse_filter_is_feasible_and_converges(tiny_problem, small_plan):
    with pytest.raises(InputError, match="coarse_kernel"):
        solve_inverse_filter(tiny_problem)
    p = small_plan.problem
    s = solve_inverse_filter(p)
    assert np.all(s.dwell_s >= 0)
    assert s.residual_rms_nm < 0.1 * small_plan.before[0]
    # it lifts the whole map to keep dwell non-negative: far more dwell than ours
    assert s.total_s > 5 * small_plan.dwell.total_s


def test_feed_limits_bound_the_dwell(small_map, small_spot):
    plan = plan_polishing(
        small_map, small_spot, spacing_mm=0.5, max_feed_mm_min=6000.0, min_feed_mm_min=120.0
    )
    t = plan.dwell.dwell_s[plan.problem.dwell_mask]
    assert t.min() >= 0.5 / 100.0 - 1e-15
    assert t.max() <= 0.5 / 2.0 + 1e-15
    with pytest.raises(InputError, match="exceeds the maximum"):
        dwell_bounds(np.ones((3, 3), bool), 0.5, min_dwell_s=1.0, max_dwell_s=0.5)
    with pytest.raises(InputError, match="max_feed"):
        dwell_bounds(np.ones((3, 3), bool), 0.5, max_feed_mm_min=0.0)


def test_dwell_points_past_the_edge_make_the_edge_converge(small_map, small_spot):
    def edge_rms(plan):
        X, Y = plan.grid.grid()
        ring = plan.objective & (np.hypot(X, Y) > 0.5 * plan.clear_aperture_mm - 2.0)
        res = (plan.initial_nm - plan.ideal_removal_nm)[ring]
        return float(np.sqrt(np.mean((res - res.mean()) ** 2)))

    extended = plan_polishing(small_map, small_spot)
    assert extended.dwell.x_mm.max() > 0.5 * extended.clear_aperture_mm + 2.0
    clipped = plan_polishing(small_map, small_spot, extend_mm=0.0)
    assert edge_rms(extended) < 0.5 * edge_rms(clipped)


def test_dwell_map_interface(small_plan):
    d = small_plan.dwell
    assert d.dwell_s.shape == (d.y_mm.size, d.x_mm.size)
    assert np.all(np.diff(d.x_mm) > 0) and np.all(np.diff(d.y_mm) > 0)
    assert d.total_s == pytest.approx(d.dwell_s.sum())
    assert d.spacing_mm == pytest.approx(0.5)
    assert np.all(d.dwell_s >= 0)
    with pytest.raises(ValueError):
        d.dwell_s[0, 0] = 1.0  # read-only
    with pytest.raises(InputError, match="≥ 0"):
        DwellMap(d.x_mm, d.y_mm, -d.dwell_s)
    with pytest.raises(InputError, match="shape"):
        DwellMap(d.x_mm[:-1], d.y_mm, d.dwell_s)


def _dense_objective(p, obj, x):
    """f and ∇f of DwellObjective written out with the dense matrix (the reference)."""
    A, idx = dense_matrix(p)
    z = p.target_nm[p.objective]
    r = A @ (x.flat[idx] * obj.s) - z
    r -= r.mean()
    dm = p.dwell_mask
    gx = np.diff(x, axis=1) * (dm[:, 1:] & dm[:, :-1])
    gy = np.diff(x, axis=0) * (dm[1:] & dm[:-1])
    a = obj.smoothing / obj.nvar
    f = 0.5 * obj.c * float(r @ r) + 0.5 * a * float(np.sum(gx**2) + np.sum(gy**2))
    f += obj.time_weight * float(x.sum()) / obj.nvar
    lap = np.zeros_like(x)
    lap[:, :-1] -= gx
    lap[:, 1:] += gx
    lap[:-1] -= gy
    lap[1:] += gy
    g = np.zeros_like(x)
    g.flat[idx] = obj.s * obj.c * ((A - A.mean(axis=0)).T @ r)
    g += a * lap + obj.time_weight / obj.nvar
    return f, g * dm


@pytest.mark.parametrize("which", ["tiny", "small"])
def test_objective_matches_the_dense_matrix(which, tiny_problem, small_plan):
    """The FFT objective (smoothness term in Fourier space, dwell stride 1 and 2)."""
    p = tiny_problem if which == "tiny" else small_plan.problem
    rng = np.random.default_rng(1)
    x = rng.random(p.dwell_mask.shape) * p.dwell_mask
    for single, tol in ((False, 1e-12), (True, 2e-6)):
        obj = DwellObjective(p, smoothing=1e-3, time_weight=1e-5, single=single)
        f_ref, g_ref = _dense_objective(p, obj, x)
        f, g = obj.value_grad(x)
        assert f == pytest.approx(f_ref, rel=tol)
        assert obj.value(x) == pytest.approx(f_ref, rel=tol)
        assert np.abs(g - g_ref).max() <= tol * np.abs(g_ref).max()
        # the Hessian product is the gradient's change (f is quadratic)
        v = rng.standard_normal(x.shape) * p.dwell_mask
        g2 = obj.value_grad(x + v)[1]
        assert np.abs(obj.hess(v) - (g2 - g)).max() <= 10 * tol * np.abs(g2 - g).max()


def test_newton_reaches_the_bounded_least_squares_optimum(tiny_problem, lsq_refs):
    p = tiny_problem
    for smoothing in (1e-3, 0.0):
        ref = lsq_refs[smoothing]
        ours = solve_newton(p, smoothing=smoothing, time_weight=0.0)
        assert ours.method == "newton"
        assert ours.residual_rms_nm <= ref.residual_rms_nm * 1.01
        assert np.all(ours.dwell_s >= 0)
    # the default (smoothing and least total dwell) within 1 % of the unregularised optimum
    ref0 = lsq_refs[0.0]
    assert solve_newton(p).residual_rms_nm <= 1.01 * ref0.residual_rms_nm


@pytest.mark.parametrize("method", ["newton", "apg"])
def test_bounds_and_feed_limits_hold_exactly(method, small_map, small_spot):
    """Both feed limits bind somewhere; every dwell lies inside them, exactly."""
    plan = plan_polishing(
        small_map,
        small_spot,
        spacing_mm=0.5,
        max_feed_mm_min=1200.0,
        min_feed_mm_min=300.0,
        method=method,
    )
    p = plan.problem
    t = plan.dwell.dwell_s
    dm = p.dwell_mask
    lo, hi = 60 * 0.5 / 1200.0, 60 * 0.5 / 300.0
    assert np.all(p.lower_s[dm] == lo) and np.all(p.upper_s[dm] == hi)
    assert t[dm].min() >= lo and t[dm].max() <= hi
    assert np.all(t[~dm] == 0)
    assert np.any(t[dm] == lo) and np.any(t[dm] == hi)


def _budget_reference(p, total_s, smoothing=1e-3, start=None):
    """min ½‖A t − z‖² + smoothing, t ≥ 0, Σ t ≤ total, by SLSQP on the dense matrix."""
    A, idx = dense_matrix(p)
    obj = DwellObjective(p, smoothing=smoothing, time_weight=0.0)
    z = p.target_nm[p.objective]
    Ac, zc = (A - A.mean(axis=0)) * obj.s, z - z.mean()
    col = -np.ones(p.dwell_mask.shape, dtype=np.intp)
    col.flat[idx] = np.arange(idx.size)
    pairs = [
        np.stack([a[(a >= 0) & (b >= 0)], b[(a >= 0) & (b >= 0)]], axis=1)
        for a, b in ((col[:, :-1], col[:, 1:]), (col[:-1, :], col[1:, :]))
    ]
    pr = np.concatenate(pairs)
    D = np.zeros((pr.shape[0], idx.size))
    D[np.arange(pr.shape[0]), pr[:, 0]] = -1.0
    D[np.arange(pr.shape[0]), pr[:, 1]] = 1.0
    a = smoothing / idx.size
    H = obj.c * Ac.T @ Ac + a * D.T @ D
    b = obj.c * Ac.T @ zc

    def fg(v):
        hv = H @ v
        return 0.5 * float(v @ hv) - float(b @ v), hv - b

    starts = [np.full(idx.size, 0.5 * total_s / idx.size / obj.s)]
    if start is not None:
        starts.append(start.flat[idx] / obj.s)
    best = None
    for v0 in starts:  # SLSQP only descends: from ours it can only find better
        res = optimize.minimize(
            fg,
            v0,
            jac=True,
            method="SLSQP",
            bounds=[(0, None)] * idx.size,
            constraints=[
                {
                    "type": "ineq",
                    "fun": lambda v: total_s / obj.s - v.sum(),
                    "jac": lambda v: -np.ones_like(v),
                }
            ],
            options={"maxiter": 100, "ftol": 1e-12},
        )
        if best is None or res.fun < best.fun:
            best = res
    t = np.zeros(p.dwell_mask.shape)
    t.flat[idx] = np.maximum(best.x, 0) * obj.s
    return t


def test_dwell_budget(tiny_problem):
    p = tiny_problem
    free = solve_newton(p)
    budget = 0.6 * free.total_s
    ours = solve_newton(p, max_total_s=budget)
    assert ours.total_s <= budget * (1 + 1e-12)
    assert ours.total_s == pytest.approx(budget, rel=1e-9)  # it binds
    assert ours.residual_rms_nm > free.residual_rms_nm
    ref = _budget_reference(p, budget, start=ours.dwell_s)
    assert ref.sum() <= budget * (1 + 1e-6)
    assert ours.residual_rms_nm <= 1.01 * p.residual_rms(ref)
    # a budget that does not bind changes nothing
    loose = solve_newton(p, max_total_s=10 * free.total_s)
    assert loose.residual_rms_nm == pytest.approx(free.residual_rms_nm, rel=1e-6)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(InputError, match="max_total_s"):
            solve_newton(p, max_total_s=bad)


def test_budget_below_the_feed_minimum_is_input_error(small_map, small_spot):
    with pytest.raises(InputError, match="below the minimum dwell"):
        plan_polishing(
            small_map, small_spot, spacing_mm=0.5, max_feed_mm_min=600.0, max_total_s=1.0
        )
    with pytest.raises(InputError, match="needs method 'newton'"):
        plan_polishing(small_map, small_spot, method="apg", max_total_s=100.0)


def test_warm_start(small_plan):
    p = small_plan.problem
    cold = solve_newton(p)
    warm = solve_newton(p, start=cold.dwell_s)
    n = [int(s.message.split("; ")[1].split()[0]) for s in (cold, warm)]
    assert n[1] < n[0]
    assert warm.residual_rms_nm <= cold.residual_rms_nm * (1 + 1e-3)
    with pytest.raises(InputError, match="start"):
        solve_newton(p, start=np.zeros((3, 3)))
    with pytest.raises(InputError, match="workers"):
        solve_newton(p, workers=0)


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(2, 40),
    seed=st.integers(0, 2**31 - 1),
    frac=st.floats(0.0, 1.0),
    capped=st.booleans(),
)
def test_projection_onto_the_budget(n, seed, frac, capped):
    """clip(y + θ) onto {lo ≤ x ≤ hi, Σx = T}: feasible, and one shift θ on the points inside."""
    rng = np.random.default_rng(seed)
    dm = np.ones((1, n), bool)
    lo = rng.random((1, n)) * 0.5
    hi = lo + rng.random((1, n)) * 2 if capped else np.full((1, n), np.inf)
    y = rng.standard_normal((1, n)) * 3
    top = float(hi.sum()) if capped else float(lo.sum()) + 10.0 * n
    total = float(lo.sum()) + frac * (top - float(lo.sum()))
    fake = SimpleNamespace(p=SimpleNamespace(dwell_mask=dm), lo=lo, hi=hi)
    x = _project_total(fake, y, total)
    assert np.all(x >= lo) and np.all(x <= hi)
    assert float(x.sum()) == pytest.approx(total, rel=1e-9, abs=1e-9)
    inside = (x > lo + 1e-9) & (x < hi - 1e-9)
    if inside.sum() >= 2:
        shift = (x - y)[inside]
        assert np.ptp(shift) <= 1e-7 * max(1.0, float(np.abs(shift).max()))
    # the points on a bound lie beyond the shift
    if inside.any():
        theta = float(np.median((x - y)[inside]))
        assert np.all(y[x <= lo] + theta <= lo[x <= lo] + 1e-7)
        if capped:
            assert np.all(y[x >= hi] + theta >= hi[x >= hi] - 1e-7)
    assert math.isfinite(float(x.sum()))


def test_replan_starts_newton_from_the_plan(small_plan):
    """A re-plan for a neighbouring target, warm or cold, reaches the same residual."""
    from mrfpos.polishing.plan import replan

    X, Y = small_plan.grid.grid()
    target = small_plan.initial_nm + 0.5 * np.cos(X / 3.0) * np.sin(Y / 4.0)
    warm = replan(small_plan, target)
    cold = replan(small_plan, target, warm_start=False)
    assert warm.solution.method == cold.solution.method == "newton"
    assert warm.solution.residual_rms_nm <= 1.005 * cold.solution.residual_rms_nm
    dm = warm.problem.dwell_mask
    assert np.all(warm.dwell.dwell_s[dm] >= warm.problem.lower_s[dm])


def test_kernel_spectra_pad_the_kernel_of_each_level(small_spot):
    """A level's kernel sampled once serves every larger window: the spectra match a
    kernel sampled on that window (the spot's support lies inside its own shape)."""
    from mrfpos.polishing._grid import Convolver
    from mrfpos.polishing.pose_removal import KernelSpectra
    from mrfpos.polishing.removal import TransformedRemoval

    for spot in (small_spot, TransformedRemoval(small_spot, width_scale=1.1, asymmetry=0.05)):
        cache = KernelSpectra(spot, 0.25)
        for level, deepest in ((0.25, 0.25), (0.25, 0.28), (0.24, 0.3)):
            window = spot.kernel_shape(deepest, 0.25)
            conv = Convolver((41, 41), window)
            direct = conv.spectrum(spot.kernel(level, 0.25, shape=window))
            got = cache.get(level, conv)
            assert np.abs(got - direct).max() <= 1e-12 * np.abs(direct).max()
