"""The command line: normal-error, demo, --version, and bad input → exit 2, one line."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from mrfpos.cli import main
from tests.geometry.test_workpiece import BAD


def run(capsys, *args):
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_version(capsys):
    import mrfpos

    code, out, _ = run(capsys, "--version")
    assert code == 0 and out.strip() == f"mrfpos {mrfpos.__version__}"


def test_normal_error_json(capsys):
    code, out, err = run(
        capsys, "normal-error", "--workpiece", "flat", "--pose", "0,0,0.004,0,0,0", "--json"
    )
    assert code == 0
    data = json.loads(out)
    assert data["max_abs_um"] == pytest.approx(4.0, abs=1e-9)
    assert data["rms_um"] == pytest.approx(4.0, abs=1e-9)


def test_negative_pose_value_and_plot(capsys, tmp_path):
    png = tmp_path / "map.png"
    code, out, err = run(
        capsys, "normal-error", "-w", "sphere", "--pose", "-0.01,0,0,0,0,0", "--plot", str(png)
    )
    assert code == 0, err
    assert png.stat().st_size > 1000
    assert "max |n| = 1.250" in err and out == ""


def test_sweep(capsys, tmp_path):
    png = tmp_path / "sweep.png"
    code, out, err = run(capsys, "normal-error", "--sweep", "--grid", "2", "--plot", str(png))
    assert code == 0, err
    assert "paper 9.53" in err and png.exists()
    code, out, err = run(
        capsys, "normal-error", "--sweep", "--grid", "2", "--plot", str(png), "--json"
    )
    data = json.loads(out)
    # Z: n = dz at the vertex; X: dx·r/R on the R = 400 mm sphere (first order).
    assert data["dofs"]["z"]["max_abs_um"][3] == pytest.approx(20.0, rel=1e-9)
    assert data["dofs"]["x"]["slope_um_per_unit"] == pytest.approx(1000 * 50 / 400, rel=2e-3)


@pytest.mark.parametrize("case", sorted(BAD))
def test_workpiece_errors_exit_2_with_one_line(capsys, tmp_path, case):
    text, expected = BAD[case]
    p = tmp_path / "w.toml"
    p.write_text(text)
    code, out, err = run(capsys, "normal-error", "-w", str(p), "--pose", "0,0,0,0,0,0")
    assert code == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0] and "Traceback" not in err


@pytest.mark.parametrize(
    "args, expected",
    [
        (["--pose", "1,2,3"], "--pose"),
        (["--pose", "0,0,0,0,0,0", "--grid", "0"], "grid"),
        (["--pose", "0,0,0,0,0,0", "--tool-axis", "y"], "--tool-axis"),
        ([], "--pose: required"),
    ],
)
def test_bad_options_exit_2(capsys, args, expected):
    code, out, err = run(capsys, "normal-error", "-w", "flat", *args)
    assert code == 2 and expected in err and len(err.strip().splitlines()) == 1


def test_entry_point_subprocess(tmp_path):
    """The installed script: exit status and streams as a user sees them."""
    p = tmp_path / "bad.toml"
    p.write_text(BAD["R = 0"][0])
    cmd = [
        sys.executable,
        "-m",
        "mrfpos.cli",
        "normal-error",
        "-w",
        str(p),
        "--pose",
        "0,0,0,0,0,0",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "surface.radius" in proc.stderr
    assert proc.stdout == ""


def test_typer_exit_code_is_returned():
    import typer

    from mrfpos.cli import app

    @app.command("_exit-three", hidden=True)
    def _exit_three() -> None:
        raise typer.Exit(3)

    try:
        assert main(["_exit-three"]) == 3
    finally:
        app.registered_commands.pop()


@pytest.mark.parametrize(
    "args, code, expected",
    [
        (["normal-error", "-w", "flat", "--pose", "0,0,0,0,0,0", "--grid", "abc"], 2, "--grid"),
        (["normal-error", "--bogus"], 2, "--bogus"),
        (["nosuch"], 2, "nosuch"),
    ],
)
def test_usage_errors_exit_2_on_one_line(capsys, args, code, expected):
    rc, out, err = run(capsys, *args)
    assert rc == code and out == ""
    assert len(err.strip().splitlines()) == 1 and expected in err and "internal" not in err


def test_no_arguments_prints_help(capsys):
    rc, out, err = run(capsys)
    assert rc == 0 and "normal-error" in (out + err)


def test_unwritable_outputs_exit_2(capsys, tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    for args, expected in (
        (
            ["normal-error", "-w", "flat", "--pose", "0,0,0,0,0,0", "--plot", str(tmp_path)],
            f"{tmp_path}: is a folder, not a file to write",
        ),
        (["demo", "--out", str(afile / "sub")], f"--out: {afile / 'sub'}: cannot write"),
    ):
        rc, _out, err = run(capsys, *args)
        assert rc == 2 and expected in err, (args, err)
        assert len(err.strip().splitlines()) == 1


def test_outputs_get_normal_permissions(capsys, tmp_path):
    import os
    import stat

    png = tmp_path / "map.png"
    rc, _, _ = run(
        capsys, "normal-error", "-w", "flat", "--pose", "0,0,0.001,0,0,0", "--plot", str(png)
    )
    assert rc == 0
    mode = stat.S_IMODE(os.stat(png).st_mode)
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask
