"""The records read back exactly what they write, and each check is made where they are read."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mrfpos import InputError
from mrfpos.geometry.workpiece import workpiece_digest
from mrfpos.probe.localize import locate
from mrfpos.probe.records import (
    LocatedPose,
    ProbeReading,
    VisionPrior,
    read_located,
    read_probe,
    read_vision,
    sidecar_path,
)
from tests.probe.conftest import TABLE6_POSE, exact_setup

VISION = {
    "x": 50.001,
    "y": 9.998,
    "c": 0.002,
    "std": [0.00123, 0.00123, 0.00167],
    "warnings": ["marker 2: low contrast"],
    "markers": [{"index": 1, "x": 60.0, "y": 10.0}, {"index": 2, "x": 40.0, "y": 10.0}],
    "centre_method": "fit",  # a further key of the pipeline's: allowed, not kept
}


def test_vision_prior_round_trip_and_the_contract_shape(tmp_path):
    v = VisionPrior.from_dict(VISION)
    assert (v.x, v.y, v.c, v.std) == (50.001, 9.998, 0.002, (0.00123, 0.00123, 0.00167))
    np.testing.assert_array_equal(v.markers_mm, [[60.0, 10.0], [40.0, 10.0]])
    d = v.to_dict()
    assert {"x", "y", "c", "std"} <= set(d)  # the contract's vision result
    again = VisionPrior.from_dict(d)
    assert again.to_dict() == d and again.warnings == v.warnings
    (tmp_path / "v.json").write_text(json.dumps(d))
    assert read_vision(tmp_path / "v.json").to_dict() == d
    # a job's σ replaces the pipeline's and says so
    j = v.with_std(0.002, None)
    assert j.std == (0.002, 0.002, 0.00167) and j.std_from == "job"


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        ({"std": [0.001, 0.0, 0.001]}, "std: must be positive"),
        ({"c": "zero"}, "c: expected a number"),
        ({"warnings": "bad"}, "warnings: expected a list of strings"),
        ({"markers": [{"x": 1, "y": 2}]}, "markers: expected two markers"),
        ({"markers": [{"x": 1, "y": 2}, {"x": 1}]}, r"markers\[1\]: y"),
    ],
)
def test_vision_prior_checks_name_the_key(edit, match):
    with pytest.raises(InputError, match=match):
        VisionPrior.from_dict(VISION | edit, "v.json")


def test_probe_reading_keeps_its_radius_plan_and_part_in_the_sidecar(tmp_path, workpieces):
    wp = workpieces["flat"]
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(5, 3))
    app = np.tile([0.0, 0.0, -1.0], (5, 1))
    r = ProbeReading(
        pts,
        app,
        tip_radius_mm=0.9998,
        tip_radius_source="effective 0.999800 mm",
        plan_id="ABC",
        control="linuxcnc",
        workpiece="flat",
        workpiece_digest=workpiece_digest(wp),
    )
    files = r.write(tmp_path / "points.csv")
    assert files["sidecar"] == sidecar_path(files["points"]) == tmp_path / "points.csv.json"
    assert files["points"].read_text().splitlines()[0] == "x,y,z,i,j,k"
    back = read_probe(files["points"])
    np.testing.assert_allclose(back.points, pts, atol=1e-9)
    np.testing.assert_allclose(back.approach, app)
    assert back.metadata() == r.metadata()
    assert back.radius(wp) == (0.9998, "effective 0.999800 mm")
    # to_dict and from_dict: the same record
    again = ProbeReading.from_dict(json.loads(json.dumps(r.to_dict())))
    assert again.metadata() == r.metadata()
    np.testing.assert_array_equal(again.points, r.points)
    # a reading of the flat is refused for the sphere
    back.check_workpiece(wp)
    with pytest.raises(InputError, match=r"measured on flat \[.*\], not on sphere"):
        back.check_workpiece(workpieces["sphere"])


def test_a_csv_without_its_sidecar_or_with_another_ones(tmp_path, workpieces):
    p = tmp_path / "p.csv"
    p.write_text("x,y,z\n1,2,3\n4,5,6\n7,8,10\n")
    plain = read_probe(p)
    assert plain.tip_radius_mm is None and plain.workpiece_digest == ""
    r, source = plain.radius(workpieces["flat"])  # the shipped flat's nominal tip
    assert r == workpieces["flat"].tip_radius_mm and "not compensated" in source
    ProbeReading(plain.points, tip_radius_mm=1.0).write(tmp_path / "q.csv")
    side = tmp_path / "q.csv.json"
    (tmp_path / "q.csv").write_text("x,y,z\n1,2,3\n4,5,6\n7,8,11\n")  # edited afterwards
    with pytest.raises(InputError, match=r"q\.csv\.json: written for another q\.csv"):
        read_probe(tmp_path / "q.csv")
    side.write_text(json.dumps({"format": "something else"}))
    with pytest.raises(InputError, match="not a probe sidecar"):
        read_probe(tmp_path / "q.csv")


def test_the_localization_carries_the_workpiece_digest(tmp_path, workpieces):
    wp = workpieces["asphere-1"]
    _, pts, vis = exact_setup(wp, TABLE6_POSE)
    loc = locate(wp, pts, vision=vis, tip_radius=1.0)
    assert loc.workpiece == "asphere-1" and loc.workpiece_digest == workpiece_digest(wp)
    assert workpiece_digest(workpieces["flat"]) != loc.workpiece_digest
    (tmp_path / "loc.json").write_text(json.dumps(loc.to_dict()))
    back = read_located(tmp_path / "loc.json")
    assert back.to_dict() == loc.located.to_dict()
    np.testing.assert_allclose(back.pose, TABLE6_POSE, atol=1e-7)
    assert LocatedPose.from_dict(back.to_dict()).to_dict() == back.to_dict()
    assert back.check_workpiece(wp) == []
    with pytest.raises(InputError, match=r"loc\.json: the pose of asphere-1 .* not of flat"):
        back.check_workpiece(workpieces["flat"])
    # an older file, without the digest: read, and said so
    old = {"pose": loc.pose.tolist(), "std": loc.std.tolist()}
    (tmp_path / "old.json").write_text(json.dumps(old))
    warnings = read_located(tmp_path / "old.json").check_workpiece(workpieces["flat"])
    assert len(warnings) == 1 and "no workpiece digest" in warnings[0]


def test_the_vision_record_is_what_the_localization_checks(workpieces):
    wp = workpieces["asphere-1"]
    _, pts, vis = exact_setup(wp, TABLE6_POSE)
    bad = dict(vis, std=[0.005, -1.0, 0.005])
    with pytest.raises(InputError, match="std"):
        locate(wp, pts, vision=bad, tip_radius=1.0)
    a = locate(wp, pts, vision=vis, tip_radius=1.0)
    b = locate(wp, pts, vision=VisionPrior.from_dict(vis), tip_radius=1.0)
    np.testing.assert_array_equal(a.pose, b.pose)
