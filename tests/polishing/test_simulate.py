"""Polishing with positioning errors: exact reductions, signs, the paper's findings, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from mrfpos.errors import InputError
from mrfpos.polishing import (
    GaussianRemoval,
    default_surface_map,
    plan_polishing,
    simulate,
)
from mrfpos.polishing.plan import actual_removal
from mrfpos.surface.map import SurfaceMap


def test_zero_pose_error_reproduces_the_ideal_exactly(small_plan):
    r = simulate(small_plan, g_error=np.zeros(6))
    np.testing.assert_array_equal(r.residual.height_nm, r.ideal_residual.height_nm)
    assert r.eta == 1.0
    assert r.rms_after_nm == r.rms_ideal_nm
    assert r.rms_ratio == pytest.approx(r.rms_before_nm / r.rms_ideal_nm)
    assert r.depth_range_mm == (small_plan.depth_mm, small_plan.depth_mm)


@pytest.mark.parametrize("k", [1, 3, -2])
def test_whole_pixel_x_shift_equals_the_shifted_ideal_removal(small_plan, k):
    """Paper eq. 3: the part sits +Δ along x, so it receives H(x + Δ)."""
    dx = small_plan.grid.dx_mm
    H, depth = actual_removal(small_plan, [k * dx, 0, 0, 0, 0, 0])
    H0 = small_plan.ideal_removal_nm
    n = H0.shape[1]
    if k > 0:
        np.testing.assert_allclose(H[:, : n - k], H0[:, k:], atol=1e-9 * H0.max())
    else:
        np.testing.assert_allclose(H[:, -k:], H0[:, : n + k], atol=1e-9 * H0.max())
    # a flat moved in x keeps its depth
    assert np.nanmax(np.abs(depth - small_plan.depth_mm)) == 0.0


@pytest.mark.parametrize("dz", [0.02, -0.02, 0.005])
def test_uniform_z_error_changes_removal_by_the_rate_change(small_plan, dz):
    """A flat raised by dz is polished dz deeper (+ = toward the tool)."""
    rem = small_plan.removal
    d0 = small_plan.depth_mm
    H, depth = actual_removal(small_plan, [0, 0, dz, 0, 0, 0])
    np.testing.assert_allclose(depth[np.isfinite(depth)], d0 + dz, rtol=0, atol=1e-15)
    ratio = H.sum() / small_plan.ideal_removal_nm.sum()
    dx = small_plan.grid.dx_mm
    shape = rem.kernel_shape(d0 + abs(dz), dx)
    discrete = rem.kernel(d0 + dz, dx, shape=shape).sum() / rem.kernel(d0, dx, shape=shape).sum()
    assert ratio == pytest.approx(discrete, rel=1e-9)
    # and the continuous model's rate change, to the sampling of a spot 9 × 5 pixels large
    model = rem.analytic_volume_rate(d0 + dz) / rem.analytic_volume_rate(d0)
    assert ratio == pytest.approx(model, rel=1e-2)
    assert (ratio > 1) == (dz > 0)
    # a uniform normal offset is the same thing
    H2, _ = actual_removal(small_plan, np.zeros(6), normal_offset_mm=dz)
    np.testing.assert_allclose(H2, H, atol=1e-9 * H.max())


def test_c_rotation_leaves_a_symmetric_set_up_unchanged():
    """A round spot on a rotationally symmetric error: a C error changes nothing."""
    x = np.arange(-60, 61) * 0.5
    X, Y = np.meshgrid(x, x)
    r = np.hypot(X, Y) / 30.0
    h = np.where(r <= 1, 20 * (2 * r**2 - 1) + 3 * np.cos(2 * np.pi * r * 30 / 9), np.nan)
    plan = plan_polishing(SurfaceMap(h, 0.5), GaussianRemoval(fwhm_mm=4.0), spacing_mm=0.5)
    rot = simulate(plan, g_error=[0, 0, 0, 0, 0, 10])
    shift = simulate(plan, g_error=[0.3, 0, 0, 0, 0, 0])
    assert rot.eta > 0.97
    assert shift.eta < rot.eta - 0.2


def test_the_papers_findings(flat_plan_1mm):
    """Normal ≫ tangential; C least (rotational map); deeper hurts more than shallower."""
    plan = flat_plan_1mm

    def eta(g=(0, 0, 0, 0, 0, 0), n=0.0):
        return simulate(plan, g_error=g, normal_offset_mm=n).eta

    x04, c10 = eta((0.4, 0, 0, 0, 0, 0)), eta((0, 0, 0, 0, 0, 10))
    n20, n_20 = eta(n=0.02), eta(n=-0.02)
    assert n20 < x04  # 20 µm of depth error does more harm than 400 µm of shift
    assert eta(n=0.004) < eta((0.1, 0, 0, 0, 0, 0))  # 25× smaller, still worse
    assert c10 > eta((0.5, 0, 0, 0, 0, 0))  # 10° moves the rim 8 mm, yet hurts less
    assert n20 < n_20  # deeper is worse
    assert eta(n=0.04) < eta(n=-0.04)


def test_c_sensitivity_depends_on_the_map():
    """NOTES: only the non-rotationally-symmetric part of the map changes under C."""
    etas = {}
    for kind in ("rotational", "freeform"):
        m = default_surface_map(pixel_mm=1.0, kind=kind)
        plan = plan_polishing(m, workpiece="flat", spacing_mm=1.0)
        etas[kind] = simulate(plan, g_error=[0, 0, 0, 0, 0, 5]).eta
    assert etas["rotational"] > etas["freeform"] + 0.2


def test_curved_part_shift_is_a_normal_error():
    m = default_surface_map(pixel_mm=1.0)
    plan = plan_polishing(m, workpiece="sphere", spacing_mm=1.0)
    r = simulate(plan, g_error=[0.02, 0, 0, 0, 0, 0])
    lo, hi = r.depth_range_mm
    # n ≈ x·r/R at the rim of the R = 400 mm sphere: about ±2.7 µm
    assert hi - plan.depth_mm == pytest.approx(0.02 * 54.6 / 400, rel=0.05)
    assert plan.depth_mm - lo == pytest.approx(0.02 * 54.6 / 400, rel=0.05)
    assert r.eta < simulate(plan, g_error=[0.01, 0, 0, 0, 0, 0]).eta < 1


def test_bad_inputs_are_input_errors(small_map, small_spot, small_plan):
    with pytest.raises(InputError, match="all NaN"):
        simulate(SurfaceMap(np.full((50, 50), np.nan), 0.5), small_spot)
    with pytest.raises(InputError, match="too small"):
        simulate(SurfaceMap(np.zeros((5, 5)), 0.5), small_spot)
    with pytest.raises(InputError, match="larger than the clear aperture"):
        simulate(small_map, GaussianRemoval(fwhm_mm=20.0))
    for depth in (0.0, -0.1):
        with pytest.raises(InputError, match="depth"):
            simulate(small_map, small_spot, depth_mm=depth)
    with pytest.raises(InputError, match="depth falls"):
        simulate(small_plan, normal_offset_mm=-0.3)
    with pytest.raises(InputError, match="pose"):
        simulate(small_plan, g_error=[1, 2, 3])
    with pytest.raises(InputError, match="covers only"):
        simulate(small_map, small_spot, workpiece="flat")  # a 30 mm map on a 100 mm part
    with pytest.raises(InputError, match="clear aperture"):
        simulate(small_map, small_spot, clear_aperture=1.5)


def test_a_flat_map_has_nothing_to_polish(small_spot):
    """A constant map gives a zero dwell; it used to crash on the empty depth range."""
    with pytest.raises(InputError, match="nothing to polish"):
        plan_polishing(SurfaceMap(np.full((61, 61), 4.0), 0.5), small_spot)


@pytest.mark.parametrize("rms", [0.0, -3.0, float("nan")])
def test_fit_map_to_part_rejects_a_non_positive_rms(small_map, rms):
    from mrfpos.polishing.defaults import fit_map_to_part

    with pytest.raises(InputError, match="rms must be positive"):
        fit_map_to_part(small_map, 50.0, rms_nm=rms)
