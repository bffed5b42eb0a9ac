"""``mrfpos calibrate`` and ``mrfpos vision``: exit codes, JSON, files."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mrfpos.cli import main
from mrfpos.sim.camera import CameraModel, write_part_shots
from mrfpos.vision.calibration import CalibrationPoints, write_points_csv

CAM = CameraModel(
    width_px=900,
    height_px=600,
    pixel_pitch_mm=0.005,
    specks=8,
    edge_specks=2,
    scratches=1,
    offset_mm=(85.0, -12.0),
)


def _points(tmp_path, collinear=False):
    A = CAM.linear
    off = np.asarray(CAM.offset_mm)
    target = np.array([10.0, 20.0])
    uv, st = [], []
    for j in (-1, 0, 1):
        for i in (-1, 0, 1):
            stage = target - off + np.array([i * 2.5, (i if collinear else j) * 1.5])
            uv.append(np.linalg.solve(A, target - stage - off) + CAM.image_center)
            st.append(stage)
    pts = CalibrationPoints(np.array(uv), np.array(st), np.tile(target, (9, 1)))
    return write_points_csv(tmp_path / "nine.csv", pts)


def test_calibrate_json(tmp_path, capsys):
    csv_path = _points(tmp_path)
    out = tmp_path / "cal.json"
    code = main(
        [
            "calibrate",
            "--points",
            str(csv_path),
            "--out",
            str(out),
            "--image-size",
            "900x600",
            "--json",
        ]
    )
    assert code == 0
    data = json.loads(capsys.readouterr().out)
    assert np.allclose(data["matrix"], CAM.matrix, atol=1e-9)
    assert data["image_center"] == [449.5, 299.5]
    assert data["pixel_size_um"][0] == pytest.approx(10.0, rel=1e-6)
    assert data["rotation_deg"] == pytest.approx(CAM.rotation_deg, abs=1e-6)
    assert json.loads(out.read_text())["image_size"] == [900, 600]


def test_calibrate_refuses_collinear_points_with_exit_2(tmp_path, capsys):
    csv_path = _points(tmp_path, collinear=True)
    code = main(["calibrate", "--points", str(csv_path), "--out", str(tmp_path / "c.json")])
    assert code == 2
    err = capsys.readouterr().err
    assert "one line" in err and err.count("\n") == 1
    assert not (tmp_path / "c.json").exists()


def test_vision_json_and_plots(tmp_path, capsys):
    pose = [0.03, 0.02, 0, 0, 0, 0.15]
    manifest = write_part_shots(tmp_path, CAM, "flat", pose, seed=1)
    plots = tmp_path / "plots"
    code = main(
        [
            "vision",
            "--manifest",
            str(manifest),
            "--workpiece",
            "flat",
            "--json",
            "--plot",
            str(plots),
        ]
    )
    assert code == 0
    data = json.loads(capsys.readouterr().out)
    assert abs(data["x"] - 0.03) < 5e-4 and abs(data["y"] - 0.02) < 5e-4
    assert abs(data["c"] - 0.15) < 0.002
    assert len(data["std"]) == 3
    assert (plots / "edge_px_fit.png").stat().st_size > 1000
    assert (plots / "marker_2_fit.png").is_file() and (plots / "circle_residuals.png").is_file()


def test_vision_calibration_override_and_human_output(tmp_path, capsys):
    manifest = write_part_shots(
        tmp_path, CAM, "flat", [0, 0, 0, 0, 0, 0], seed=2, calibration_file="missing.json"
    )
    (tmp_path / "missing.json").unlink()
    assert main(["vision", "--manifest", str(manifest)]) == 2
    assert "missing.json: no such calibration file" in capsys.readouterr().err
    cal = tmp_path / "true.json"
    cal.write_text(
        json.dumps(
            {
                "matrix": CAM.matrix.tolist(),
                "image_center": [449.5, 299.5],
                "image_size": [900, 600],
                "rms_residual_mm": 0.0,
            }
        )
    )
    assert main(["vision", "--manifest", str(manifest), "--calibration", str(cal)]) == 0
    err = capsys.readouterr().err
    assert "centre" in err and "C" in err and math.isfinite(float(err.split("(")[1].split(",")[0]))


def test_vision_bad_manifest_exit_2(tmp_path, capsys):
    p = tmp_path / "shots.json"
    p.write_text(json.dumps({"shots": []}))
    assert main(["vision", "--manifest", str(p)]) == 2
    assert "no edge shot with side '+x'" in capsys.readouterr().err
    assert main(["vision"]) == 2


def test_vision_failed_self_check_exit_2_or_warnings_with_allow(tmp_path, capsys):
    pose = [0.03, 0.02, 0, 0, 0, 0.15]
    manifest = write_part_shots(
        tmp_path, CAM, "flat", pose, seed=3, stage_errors_mm={"marker_2.png": (0.0, 0.05)}
    )
    code = main(["vision", "--manifest", str(manifest), "--workpiece", "flat", "--json"])
    assert code == 2
    err = capsys.readouterr().err
    assert "marker shots: the markers' midpoint lies off" in err and err.count("\n") == 1
    code = main(
        ["vision", "--manifest", str(manifest), "--workpiece", "flat", "--json", "--allow-warnings"]
    )
    assert code == 0
    data = json.loads(capsys.readouterr().out)
    assert any("markers' midpoint" in w for w in data["warnings"])
    failed = [c for c in data["checks"] if not c["passed"]]
    assert failed and failed[0]["name"] == "marker position"
    # locate carries them into its verdict
    out = tmp_path / "vision.json"
    out.write_text(json.dumps(data))
    from mrfpos.probe.records import read_vision

    assert read_vision(out).warnings == tuple(data["warnings"])


def test_calibrate_with_a_dot_grid_target(tmp_path, capsys):
    import cv2

    from mrfpos.sim.camera import write_calibration_sequence

    cam = CameraModel(
        width_px=900, height_px=600, pixel_pitch_mm=0.005, specks=3, edge_specks=0, scratches=0
    ).with_distortion_px(5.0)
    csv = write_calibration_sequence(
        tmp_path, cam, step_mm=(2.5, 1.5), write_images=False, dot_grid_pitch_mm=0.5
    )
    assert (tmp_path / "target.png").is_file()
    out = tmp_path / "cal.json"
    args = ["calibrate", "--points", str(csv), "--out", str(out), "--image-size", "900x600"]
    assert main([*args, "--target", str(tmp_path / "target.png"), "--pitch", "0.5", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["model"] == "affine+distortion"
    assert data["distortion"]["n_points"] > 50
    assert json.loads(out.read_text())["model"] == "affine+distortion"
    # Without the target the affine fit says its residual shows distortion.
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "residual shows radial lens distortion" in err
    # A target image of another size is refused before anything is written.
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.full((100, 100), 128, np.uint8))
    out.unlink()
    assert main([*args, "--target", str(small)]) == 2
    assert "--target" in capsys.readouterr().err and not out.exists()
