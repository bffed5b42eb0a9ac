"""The closed loop on the LinuxCNC sim: the machine positions the part by itself.

A part is clamped on the sim-machine at a hidden pose (a manual-alignment residual drawn
from ``mrfpos.sim.alignment.manual_alignment_model``) near its nominal fixture pose. With
the camera calibrated on the machine (``calibrate --machine``: the nine-point calibration on
its target, frames grabbed through pylon's camera emulation) and the stylus qualified on its
reference sphere (``probe-calibrate run --machine``), one ``mrfpos setup --apply`` does the
rest through linuxcncrsh and pylon: camera shots rendered from the machine's physical
position, vision, the measuring program run on LinuxCNC (its probe touching the part's true
surface), localization, the work offset written. Then the controller's own status shows G54
active holding the located x, y, z, c, and the corrected program written for that offset
(``program --work-offset linuxcnc``, the A/B tilt in the program) runs on it block by block
through the planned machine-frame points.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from mrfpos.cli import main
from mrfpos.geometry import load_workpiece
from mrfpos.machine.program import plan_program
from mrfpos.polishing.dwell import load_dwell_npz
from mrfpos.probe.noise import PAPER_TOLERANCE
from mrfpos.sim.alignment import manual_alignment_model
from mrfpos.sim.linuxcnc import part_scene

from .conftest import NOMINAL, run_setup

SEEDS = {"flat": 1101, "sphere": 1102, "asphere-1": 1103}


def _cli(*args) -> None:
    rc = main([str(a) for a in args])
    assert rc == 0, f"mrfpos {' '.join(str(a) for a in args)} exited {rc}"


def _dwell_npz(path):
    x = np.linspace(-20.0, 20.0, 5)
    y = np.linspace(-15.0, 15.0, 4)
    X, Y = np.meshgrid(x, y)
    np.savez(path, x_mm=x, y_mm=y, dwell_s=0.2 + 0.1 * np.exp(-(X**2 + Y**2) / 300.0))
    return path


def _path_lines(text: str, n_points: int) -> list[int]:
    """1-based file lines whose moves end at the path's points 0 … n − 1."""
    lines = text.splitlines()
    start = lines.index("(PATH START)") + 1  # 1-based number of the marker line
    return [start - 1] + [start + j for j in range(1, n_points)]


@pytest.mark.parametrize("part", ["flat", "sphere", "asphere-1"])
def test_closed_loop_on_linuxcnc(part, sim, calibrated, tmp_path):
    wp = load_workpiece(part)
    rng = np.random.default_rng(SEEDS[part])
    g_true, _ = manual_alignment_model(wp).perturb(NOMINAL, rng)
    sim.place(part, g_true)
    sim.mdi("G10 L2 P1 X0 Y0 Z0 R0")  # the last part's offset is not this one's business
    rc, res = run_setup(calibrated, part, tmp_path / "out", "--apply")
    assert rc == 0 and res["outcome"] == "applied", res
    pose, std = np.array(res["pose"]), np.array(res["std"])
    err = pose - g_true
    assert np.all(np.abs(err) <= 3 * std), (err, std)
    assert np.all(np.abs(err[:2]) <= 0.003) and abs(err[2]) <= 0.002, err
    assert res["within_tolerance"] and np.all(np.abs(err) <= PAPER_TOLERANCE)
    # the controller's own status: G54 active, holding the located x, y, z and c
    status = sim.status()
    assert status["g5x_index"] == 1
    assert np.allclose(status["g5x_offset"][:3], pose[:3], atol=1e-6)
    assert abs(status["rotation_xy"] - pose[5]) < 1e-6
    off = res["offsets"]
    assert np.allclose([off["x"], off["y"], off["z"], off["c"]], pose[[0, 1, 2, 5]], atol=1e-6)

    # the corrected program for that offset runs through the planned machine-frame points
    located = tmp_path / "out" / "located.json"
    loc = json.loads(located.read_text())
    dwell = _dwell_npz(tmp_path / "dwell.npz")
    _cli(
        "program",
        "--dwell",
        dwell,
        "-w",
        part,
        "--located",
        located,
        "--work-offset",
        "linuxcnc",
        "--decimals",
        "6",
        "--out",
        tmp_path / "corrected.ngc",
    )
    text = (tmp_path / "corrected.ngc").read_text()
    assert "THE REST OF THE POSE [THE A/B TILT] IS APPLIED HERE" in text
    planned = plan_program(load_dwell_npz(dwell), part, np.array(loc["pose"]))
    sim.set_scene({"tip_radius_mm": 1.0, "bodies": []})
    try:
        steps = sim.run(tmp_path / "corrected.ngc", step=True)
        assert steps["ok"], steps["errors"]
        at = {p["line"]: np.array(p["actual_position"]) for p in steps["positions"]}
        lines = _path_lines(text, planned.n_points)
        assert set(lines) <= set(at), "the controller did not stop at every path point"
        got = np.array([at[k] for k in lines])
        assert np.max(np.abs(got[:, :3] - planned.xyz_mm)) < 1e-3  # 1 µm
        assert np.max(np.abs(got[:, 3:5] - planned.ab_deg)) < 1e-6
    finally:
        sim.mdi("G10 L2 P1 X0 Y0 Z0 R0")  # the next measuring program needs G54 zero
        sim.place(part, g_true)  # the probe's bodies back


def test_a_touch_that_does_not_trigger_stops_the_program(sim, tmp_path):
    """The part is smaller than planned: the first outer touch finds nothing, G38.2 stops the
    program with the controller's error, and the reader refuses the short log."""
    small = tmp_path / "small.toml"
    small.write_text(
        'name = "flat"\n[surface]\nkind = "plane"\naperture = 60.0\n[outline]\ndiameter = 60.0\n'
    )
    log = tmp_path / "probe.log"
    _cli(
        "probe-program",
        "-w",
        "flat",
        "--nominal-pose",
        ",".join(map(str, NOMINAL)),
        "--log",
        log,
        "--out",
        tmp_path / "probe.ngc",
    )
    sim.set_scene(part_scene(small, NOMINAL, tip_radius_mm=1.0))
    run = sim.run(tmp_path / "probe.ngc")
    assert not run["ok"]
    assert any("G38.2" in e and "without making contact" in e for e in run["errors"])
    rc = main(
        [
            "probe-read",
            str(log),
            "--plan",
            str(tmp_path / "probe.plan.json"),
            "--out",
            str(tmp_path / "points.csv"),
        ]
    )
    assert rc == 2 and not (tmp_path / "points.csv").exists()
    # the controller still runs programs afterwards (checked, restarted if it was wedged)
    sim.set_scene(part_scene("flat", NOMINAL, tip_radius_mm=1.0))
    ok = sim.mdi("G90 G0 Z40")
    assert not ok["errors"] and abs(ok["status"]["position"][2] - 40.0) < 1e-9


def test_a_false_trigger_is_refused_by_name(sim, tmp_path, capsys):
    """A chip on the part: the probe triggers on it, far from the surface; probe-read says
    which point and how far, exits 2 and writes nothing. The same log against another
    part's plan is refused too."""
    log = tmp_path / "probe.log"
    _cli(
        "probe-program",
        "-w",
        "flat",
        "--nominal-pose",
        ",".join(map(str, NOMINAL)),
        "--points",
        "4",
        "--log",
        log,
        "--out",
        tmp_path / "probe.ngc",
    )
    plan = json.loads((tmp_path / "probe.plan.json").read_text())
    contact = np.array(plan["points"][2]["contact"])
    chip = {"kind": "sphere", "centre": (contact + np.array([0, 0, 0.3])).tolist(), "radius": 0.3}
    sim.set_scene(part_scene("flat", NOMINAL, tip_radius_mm=1.0, extra=[chip]))
    run = sim.run(tmp_path / "probe.ngc")
    assert run["ok"], run["errors"]
    capsys.readouterr()
    rc = main(
        [
            "probe-read",
            str(log),
            "--plan",
            str(tmp_path / "probe.plan.json"),
            "--out",
            str(tmp_path / "points.csv"),
        ]
    )
    err = capsys.readouterr().err
    # the ball meets the 0.6 mm chip 0.6 mm early (less the pre-travel)
    assert rc == 2 and re.search(r"point 3 triggered 0\.(59|60)\d+ mm short of the planned", err)
    assert err.count("\n") == 1 and not (tmp_path / "points.csv").exists()
    _cli(
        "probe-program",
        "-w",
        "sphere",
        "--nominal-pose",
        ",".join(map(str, NOMINAL)),
        "--points",
        "4",
        "--log",
        log,
        "--out",
        tmp_path / "other.ngc",
    )
    capsys.readouterr()
    rc = main(
        [
            "probe-read",
            str(log),
            "--plan",
            str(tmp_path / "other.plan.json"),
            "--out",
            str(tmp_path / "points.csv"),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "not of this plan" in err and not (tmp_path / "points.csv").exists()
