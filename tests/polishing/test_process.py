"""The process model: each source against an analytic case, seeding, switching, trials."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from mrfpos.errors import InputError
from mrfpos.polishing import (
    GaussianRemoval,
    MRFRemoval,
    ProcessModel,
    TransformedRemoval,
    load_process,
    realize,
    simulate_trials,
)
from mrfpos.polishing.motion import execute_raster
from mrfpos.polishing.plan import actual_removal, residual_stats
from mrfpos.polishing.process import SOURCES
from mrfpos.polishing.realization import measurement_error, raster_ripple, registered

#: Only a long-correlated rate fluctuation: a constant factor over the run (no clock).
CONSTANT_RATE = dataclasses.replace(
    ProcessModel.none(), rate_fluctuation=0.05, fluctuation_time_s=1e12, name="constant rate"
)


def test_no_process_model_polishes_exactly_as_the_plan(small_plan):
    trial = realize(None, small_plan, 0)
    for g in ([0.1, 0, 0, 0, 0, 0], [0, 0, 0.003, 0.002, 0, 1.0]):
        H, _ = actual_removal(small_plan, g)
        assert trial.stats(g) == residual_stats(small_plan.initial_nm - H, small_plan.objective)
    assert trial.ideal_stats == small_plan.ideal


def test_a_constant_rate_error_scales_the_removal(small_plan):
    trial = realize(CONSTANT_RATE, small_plan, 2)
    H = trial.ideal_removal_nm
    factor = (
        trial.executed_dwell_s[small_plan.dwell.dwell_s > 0]
        / small_plan.dwell.dwell_s[small_plan.dwell.dwell_s > 0]
    )
    assert np.ptp(factor) < 1e-4 * factor.mean()  # τ ≫ the run: one factor for all cells
    H0 = small_plan.ideal_removal_nm
    np.testing.assert_allclose(H, factor.mean() * H0, atol=1e-4 * np.abs(H0).max())
    assert abs(factor.mean() - 1) > 1e-4  # a real draw, not 1


def test_trials_are_seeded_reproducible_and_independent(small_plan):
    m = ProcessModel(seed=5)
    a, b, c = realize(m, small_plan, 1), realize(m, small_plan, 1), realize(m, small_plan, 2)
    np.testing.assert_array_equal(a.executed_dwell_s, b.executed_dwell_s)
    assert a.ideal_stats == b.ideal_stats and a.draws == b.draws
    assert a.ideal_stats != c.ideal_stats
    other_seed = realize(dataclasses.replace(m, seed=6), small_plan, 1)
    assert other_seed.draws["rate_drift"] != a.draws["rate_drift"]


def test_switching_a_source_off_keeps_the_others_draws(small_plan):
    m = ProcessModel(seed=1)
    full, no_metro = realize(m, small_plan, 0), realize(m.without("metrology"), small_plan, 0)
    for key in ("rate_drift", "spot_width_scale", "spot_asymmetry", "registration_x_mm"):
        assert full.draws[key] == no_metro.draws[key]
    assert no_metro.measurement_nm is None and full.measurement_nm is not None
    none = ProcessModel().without(*SOURCES)
    assert not none.enabled and none.describe().startswith("no process errors")


def test_every_source_raises_the_floor_and_all_together_most(small_plan):
    base = small_plan.ideal[0]
    m = ProcessModel()
    for k in range(3):  # the same trial: each source keeps its draws when the others are off
        alone = {
            s: realize(m.without(*(o for o in SOURCES if o != s)), small_plan, k).ideal_stats[0]
            for s in SOURCES
        }
        for s, rms in alone.items():
            assert rms >= base * (1 - 1e-6), (k, s)
        full = realize(m, small_plan, k).ideal_stats[0]
        # all together raise it most, and (independent errors) in quadrature: the excess
        # variances of the sources alone add up to the whole's, within 10 %
        assert full > max(alone.values()), k
        quadrature = np.sqrt(base**2 + sum(r**2 - base**2 for r in alone.values()))
        assert full == pytest.approx(quadrature, rel=0.1), k
    assert full > 2 * base


def test_execute_raster_honours_the_feed_and_acceleration():
    x = np.arange(10) * 0.5
    y = np.arange(4) * 0.5
    dwell = np.full((4, 10), 0.05)
    dwell[:, 4:6] = 0.5  # a slow patch
    free = execute_raster(x, y, dwell)
    np.testing.assert_allclose(free.cell_time_s, dwell)
    assert free.total_time_s == pytest.approx(dwell.sum())
    fed = execute_raster(x, y, dwell, max_feed_mm_min=60.0 * 0.5 / 0.1)  # min 0.1 s a cell
    np.testing.assert_allclose(fed.cell_time_s, np.maximum(dwell, 0.1))
    acc = execute_raster(x, y, dwell, max_feed_mm_min=6000.0, max_accel_mm_s2=20.0)
    assert np.all(acc.cell_time_s >= dwell - 1e-12)  # braking only adds time
    assert acc.total_time_s > fed.total_time_s * 0.5 and acc.cell_time_s.sum() > dwell.sum()
    fast = execute_raster(x, y, dwell, max_feed_mm_min=6000.0, max_accel_mm_s2=1e9)
    np.testing.assert_allclose(fast.cell_time_s, dwell, rtol=1e-5)
    # the clock runs along the boustrophedon: row 0 left to right, row 1 back
    assert np.all(np.diff(acc.cell_clock_s[0]) > 0) and np.all(np.diff(acc.cell_clock_s[1]) < 0)
    with pytest.raises(InputError, match="max feed"):
        execute_raster(x, y, dwell, max_accel_mm_s2=100.0)


@pytest.mark.parametrize("scale,asym", [(1.1, 0.0), (0.9, 0.3), (1.0, -0.4)])
def test_a_transformed_spot_keeps_its_volume_and_scales_its_width(small_spot, scale, asym):
    t = TransformedRemoval(small_spot, width_scale=scale, asymmetry=asym)
    dx = 0.02
    k0 = small_spot.kernel(0.25, dx)
    k1 = t.kernel(0.25, dx)
    assert k1.sum() == pytest.approx(k0.sum(), rel=1e-3)

    # width axis: y for a spot flowing along x; its second moment scales by scale²
    def var_y(k):
        y = (np.arange(k.shape[0]) - k.shape[0] // 2) * dx
        w = k.sum(axis=1)
        m = (w * y).sum() / w.sum()
        return (w * (y - m) ** 2).sum() / w.sum(), m

    v0, _ = var_y(k0)
    v1, m1 = var_y(k1)
    if asym == 0:
        assert v1 == pytest.approx(scale**2 * v0, rel=2e-3)
    else:
        assert np.sign(m1) == np.sign(asym)  # the heavier half moves the centroid


def test_a_turned_spot_is_the_spot_with_its_flow_turned(small_spot):
    turned = TransformedRemoval(small_spot, rotation_deg=30.0).kernel(0.25, 0.1)
    flow = dataclasses.replace(small_spot, flow_deg=30.0).kernel(0.25, 0.1, shape=turned.shape)
    np.testing.assert_allclose(turned, flow, atol=1e-9 * flow.max())
    gauss = GaussianRemoval(fwhm_mm=3.0)
    k = TransformedRemoval(gauss, rotation_deg=47.0).kernel(0.25, 0.2)
    np.testing.assert_allclose(
        k, gauss.kernel(0.25, 0.2, shape=k.shape), atol=1e-9 * gauss.peak_rate_nm_s
    )


def test_registration_by_whole_pixels_is_a_shift(small_plan):
    v = small_plan.initial_nm
    dx = small_plan.grid.dx_mm
    np.testing.assert_array_equal(np.isnan(registered(v, small_plan, [0, 0], 0.0)), np.isnan(v))
    moved = registered(v, small_plan, [2 * dx, -dx], 0.0)
    inner = np.isfinite(v[1:-3, 2:-2]) & np.isfinite(moved[2:-2, 4:])
    # the map shown at m is the part's at m − t: shifted by +2 px in x, −1 px in y
    np.testing.assert_allclose(moved[2:-2, 4:][inner], v[3:-1, 2:-2][inner], atol=1e-9)


def test_measurement_error_has_the_stated_rms(small_plan):
    m = dataclasses.replace(ProcessModel(), metrology_noise_nm=0.0, metrology_repeatability_nm=1.3)
    e = measurement_error(m, small_plan, np.random.default_rng(0))[small_plan.objective]
    assert np.sqrt(np.mean((e - e.mean()) ** 2)) == pytest.approx(1.3, rel=1e-9)
    w = dataclasses.replace(m, metrology_noise_nm=0.4, metrology_repeatability_nm=0.0)
    e = measurement_error(w, small_plan, np.random.default_rng(0))[small_plan.objective]
    dx = small_plan.grid.dx_mm  # 0.1 mm interferometer pixels averaged over dx
    assert np.std(e) == pytest.approx(0.4 * 0.1 / dx, rel=0.1)


def test_raster_ripple_of_a_gaussian_spot_is_its_poisson_sum():
    gauss = GaussianRemoval(fwhm_mm=2.0, truncate_sigma=6.0)
    s = gauss.sigma_mm(0.25)
    for pitch in (1.5, 2.0):
        m = np.arange(1, 20)
        expected = math.sqrt(2 * np.sum(np.exp(-4 * math.pi**2 * s**2 * (m / pitch) ** 2)))
        assert raster_ripple(gauss, pitch) == pytest.approx(expected, rel=0.02)
    assert raster_ripple(gauss, 0.5) < 1e-8  # a fine raster of a smooth spot: no ripple
    # with 2 pixels per pitch the simulation already holds the first harmonic
    assert raster_ripple(gauss, 2.0, stride=2) < raster_ripple(gauss, 2.0) * 0.01


def test_trials_on_the_executors_agree(small_plan):
    m = ProcessModel(seed=3)
    poses = {"a": [0.05, 0, 0, 0, 0, 0], "b": np.zeros(6)}
    serial = simulate_trials(small_plan, poses, process=m, trials=3, executor="serial")
    local = simulate_trials(small_plan, poses, process=m, trials=3, workers=2)
    for k in poses:
        np.testing.assert_allclose(serial[k].rms_after_nm, local[k].rms_after_nm, rtol=1e-12)
    b = serial["b"]
    np.testing.assert_allclose(b.rms_after_nm, b.rms_ideal_nm)  # no error: the ideal itself
    s = serial["a"].summary()
    assert s["trials"] == 3 and s["rms_ratio"] == pytest.approx(
        s["rms_before_nm"] / s["rms_after_nm"]
    )
    assert s["rms_ratio_std"] > 0
    ideal = simulate_trials(small_plan, poses["a"], trials=5, executor="serial")
    assert ideal.trials == 1  # no process model: one realisation is all there is


def test_process_specifications(tmp_path):
    m = load_process("default:rate_drift=0.02,ripple=off,max_accel_mm_s2=none", seed=4)
    assert m.rate_drift == 0.02 and m.ripple is False and m.max_accel_mm_s2 is None
    assert m.seed == 4
    off = load_process("default-metrology,rate")
    assert not off.source_on("metrology") and not off.source_on("rate") and off.source_on("spot")
    assert not load_process("none").enabled
    (tmp_path / "p.toml").write_text("[process]\nrate_drift = 0.01\nname = 'shop'\n")
    assert load_process(tmp_path / "p.toml").rate_drift == 0.01
    (tmp_path / "p.json").write_text(json.dumps({"process": ProcessModel().to_dict()}))
    assert load_process(tmp_path / "p.json") == ProcessModel()
    for bad, msg in [
        ("default:nope=1", "unknown process parameter 'nope'"),
        ("default:rate_drift=-1", "rate_drift: must be ≥ 0"),
        ("default:rate_drift=x", "not a number"),
        ("default-nosuch", "unknown source 'nosuch'"),
        ("no/such/file.toml", "no such file"),
    ]:
        with pytest.raises(InputError, match=msg):
            load_process(bad)


def test_mrf_spot_widths_follow_the_width_axis():
    spot = MRFRemoval(flow_deg=90.0)  # flowing along y: its width lies along x
    assert TransformedRemoval(spot, width_scale=1.2).width_axis == 0
    assert TransformedRemoval(MRFRemoval(), width_scale=1.2).width_axis == 1
