"""``mrfpos program`` and ``mrfpos offsets`` end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mrfpos.cli import main
from mrfpos.geometry import apply_pose_inverse, pose_matrix
from mrfpos.machine.gcode import read_gcode

POSE = "30.5,-12.25,7.5,0.004,-0.003,12.0"


@pytest.fixture
def dwell_npz(tmp_path):
    x = np.linspace(-40, 40, 21)
    y = np.linspace(-40, 40, 17)
    X, Y = np.meshgrid(x, y)
    p = tmp_path / "dwell.npz"
    np.savez(p, x_mm=x, y_mm=y, dwell_s=1.0 + np.exp(-(X**2 + Y**2) / 500.0))
    return p


def test_program_writes_a_program_that_reads_back(tmp_path, dwell_npz, capsys):
    out = tmp_path / "prog.nc"
    rc = main(
        [
            "program",
            "--dwell",
            str(dwell_npz),
            "-w",
            "sphere",
            "--pose",
            POSE,
            "--std",
            "0.002,0.002,0.001,0.001,0.001,0.002",
            "--out",
            str(out),
            "--json",
        ]
    )
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["written"] and summary["grid"] == [17, 21]
    parsed = read_gcode(out)
    head = parsed.header()
    np.testing.assert_allclose(
        [float(v) for v in head["POSE X Y Z MM A B C DEG"].split()],
        [float(v) for v in POSE.split(",")],
    )
    assert head["JOB"] == "DWELL"
    # the path's first point maps back onto the surface
    first = parsed.xyz_mm[1]
    p_w = apply_pose_inverse(pose_matrix([float(v) for v in POSE.split(",")]), first)
    assert p_w[0] == pytest.approx(-42.0, abs=1e-9)  # the first cell's outer boundary


def test_dry_run_writes_nothing(tmp_path, dwell_npz, capsys):
    out = tmp_path / "prog.nc"
    rc = main(
        [
            "program",
            "--dwell",
            str(dwell_npz),
            "-w",
            "flat",
            "--pose",
            POSE,
            "--three-axis",
            "--out",
            str(out),
            "--dry-run",
            "--max-accel",
            "200",
        ]
    )
    assert rc == 0 and not out.exists()
    err = capsys.readouterr().err
    assert "would write" in err and "dwell error" in err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--pose", "1,2,3"], "--pose"),
        (["--pose", POSE, "--max-feed", "-1"], "--max-feed"),
        (["--pose", POSE, "--std", "1,1,1,1,1,-1"], "--std"),
        (["--pose", POSE, "--raster-axis", "q"], "raster axis"),
        (["--pose", POSE, "--feed-mode", "fast"], "feed mode"),
    ],
)
def test_program_bad_input_is_exit_2(dwell_npz, capsys, args, message):
    rc = main(["program", "--dwell", str(dwell_npz), "-w", "flat", "--dry-run", *args])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_program_requires_its_inputs(capsys):
    assert main(["program", "-w", "flat", "--pose", POSE]) == 2
    assert "--dwell" in capsys.readouterr().err


@pytest.mark.parametrize("control", ["fanuc", "siemens", "heidenhain", "json"])
def test_offsets_to_stdout_and_file(tmp_path, capsys, control):
    assert main(["offsets", "--pose", POSE, "--control", control]) == 0
    text = capsys.readouterr().out
    assert text
    out = tmp_path / f"off-{control}"
    assert main(["offsets", "--pose", POSE, "--control", control, "--out", str(out)]) == 0
    assert out.read_text() == text


def test_offsets_bad_control_is_exit_2(capsys):
    assert main(["offsets", "--pose", POSE, "--control", "okuma"]) == 2
    assert "okuma" in capsys.readouterr().err


def test_located_json_feeds_both_commands(tmp_path, dwell_npz, capsys):
    g = [float(v) for v in POSE.split(",")]
    cov = np.diag([4e-6, 4e-6, 1e-6, 1e-6, 1e-6, 4e-6])
    loc = tmp_path / "loc.json"
    loc.write_text(json.dumps({"pose": g, "covariance": cov.tolist(), "method": "joint"}))
    out = tmp_path / "p.nc"
    assert (
        main(
            [
                "program",
                "--dwell",
                str(dwell_npz),
                "-w",
                "flat",
                "--located",
                str(loc),
                "--out",
                str(out),
            ]
        )
        == 0
    )
    head = read_gcode(out).header()
    np.testing.assert_allclose(
        [float(v) for v in head["POSE STD X Y Z MM A B C DEG"].split()], np.sqrt(np.diag(cov))
    )
    capsys.readouterr()
    assert main(["offsets", "--located", str(loc), "--control", "json"]) == 0
    data = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(data["covariance"], cov)
    np.testing.assert_allclose(data["matrix"], pose_matrix(g))
    loc.write_text(json.dumps({"std": [1] * 6}))
    assert main(["offsets", "--located", str(loc), "--control", "json"]) == 2
    assert "missing key 'pose'" in capsys.readouterr().err
    assert main(["offsets", "--located", str(loc), "--pose", POSE, "--control", "json"]) == 2
