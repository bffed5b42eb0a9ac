"""``mrfpos run JOB.toml`` end to end: outputs, --dry-run, --json, and bad jobs → exit 2."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from mrfpos.cli import main
from mrfpos.machine.gcode import read_gcode
from tests._jobdata import build_job


@pytest.fixture(scope="module")
def jobdata(tmp_path_factory):
    return build_job(tmp_path_factory.mktemp("cli-job"), "sphere")


@pytest.fixture
def copy(jobdata, tmp_path):
    dst = tmp_path / "job"
    shutil.copytree(jobdata.folder, dst)
    return dst


def run(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def tree(folder: Path) -> dict[str, float]:
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in folder.rglob("*")}


def test_run_writes_every_output(copy, capsys):
    code, out, err = run(capsys, "run", str(copy / "job.toml"), "--out", str(copy / "result"))
    assert code == 0, err
    assert out == ""  # human output goes to stderr
    assert "located pose (joint)" in err and "Corrected program" in err
    folder = copy / "result"
    summary = json.loads((folder / "summary.json").read_text())
    names = {p.name for p in folder.iterdir()}
    assert set(summary["files"]) == names  # and no temporary files are left
    for f in ("report.html", "sphere-test.nc", "offset-fanuc.nc", "offset-siemens.spf"):
        assert f in names
    assert {"offset-heidenhain.txt", "offset-json.json", "located.json", "dwell.npz"} <= names
    assert sum(n.startswith("fig-") for n in names) == 10
    html = (folder / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 10 and '<img src="fig-' not in html
    assert "Located pose (joint) and verdict" in html and "Work offsets" in html
    # the program parses, and its header carries the job's identity and the located pose
    parsed = read_gcode(folder / "sphere-test.nc")
    pose = np.array(parsed.header()["POSE X Y Z MM A B C DEG"].split(), float)
    np.testing.assert_allclose(pose, summary["localization"]["pose"], atol=1e-10)
    assert summary["verdict"]["within_tolerance"] is True
    assert not (copy / "out").exists()  # --out replaced the job's outputs folder


def test_json_prints_only_the_summary(copy, capsys, monkeypatch):
    # Figures are the slow part of a run and were checked above: skip them here.
    import mrfpos.workflow.outputs as report_run

    monkeypatch.setattr(report_run, "write_job_figures", lambda result, folder=None: {})
    code, out, err = run(capsys, "run", str(copy / "job.toml"), "--json")
    assert code == 0, err
    summary = json.loads(out)
    assert summary == json.loads((copy / "out" / "summary.json").read_text())
    assert summary["job"]["name"] == "sphere-test"
    assert {"pose", "std", "covariance", "matrix", "method", "tolerance"} <= set(
        summary["localization"]
    )


def test_dry_run_reads_everything_and_writes_nothing(copy, capsys):
    before = tree(copy)
    code, out, err = run(capsys, "run", str(copy / "job.toml"), "--dry-run")
    assert code == 0, err
    assert tree(copy) == before
    assert "would write into" in err and "sphere-test.nc" in err and "fig-maps.png" in err
    assert "6 shots of 1368 × 912 px" in err
    code, out, err = run(capsys, "run", str(copy / "job.toml"), "--dry-run", "--json")
    assert code == 0, err
    plan = json.loads(out)
    assert plan["written"] is False and plan["inputs"]["probe"]["n_points"] == 9
    assert str(copy / "out" / "report.html") in plan["would_write"]
    assert tree(copy) == before


def _edit(old: str, new: str):  # type: ignore[no-untyped-def]
    def f(d: Path) -> None:
        p = d / "job.toml"
        text = p.read_text()
        assert old in text
        p.write_text(text.replace(old, new))

    return f


def _garbage_image(d: Path) -> None:
    (d / "data" / "marker_1.png").write_bytes(b"\x89PNG\r\n\x1a\nbroken")


def _truncated_image(d: Path) -> None:  # issue 20: libpng's own line came first
    p = d / "data" / "marker_1.png"
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])


def _bad_probe_csv(d: Path) -> None:
    (d / "data" / "probe.csv").write_text("x,y,z\n1,2,3\n4,5\n")


def _no_vision(d: Path) -> None:
    text = (d / "job.toml").read_text()
    start, end = text.index("[vision]"), text.index("[probe]")
    (d / "job.toml").write_text(text[:start] + text[end:])


ERRORS = [
    (_edit('points = "data/probe.csv"', 'points = "data/gone.csv"'), "probe.points: data/gone.csv"),
    (_edit('description = "virtual', 'colour = "red"\ndescription = "virtual'), "'colour'"),
    (_edit("spacing = 2.0", 'spacing = "2 mm"'), "polishing.spacing: wrong type str"),
    (_edit("five_axis = true", "five_axis = 1"), "machine.five_axis: wrong type int"),
    (_garbage_image, "vision.shots: shot marker_1.png: cannot read the image"),
    (_truncated_image, "(libpng error: Read Error)"),
    (_edit("spacing = 2.0", 'spacing = 2.0\nprocess = "/etc/passwd"'), "polishing.process"),
    (_bad_probe_csv, "probe.points:"),
    (_edit('surface = "data/initial.npz"', 'surface = "data"'), "polishing.surface: data:"),
    (_no_vision, "undetermined"),
]


@pytest.mark.parametrize(("spoil", "message"), ERRORS)
def test_a_bad_job_is_one_line_exit_2_and_writes_nothing(copy, capfd, spoil, message):
    # capfd: also OpenCV's own log lines (a broken PNG) would show
    spoil(copy)
    before = tree(copy)
    code, out, err = run(capfd, "run", str(copy / "job.toml"))
    assert code == 2
    assert out == ""
    lines = err.splitlines()
    assert len(lines) == 1, err  # exactly one line: no blank line from a progress display
    assert lines[0].startswith(f"mrfpos: error: {copy / 'job.toml'}: ")
    assert message in lines[0]
    assert tree(copy) == before  # nothing written, not even the output folder


def test_dry_run_checks_the_process_model(copy, capfd):
    # issue 20: a process outside the job's folder was read, and --dry-run never looked
    _edit("spacing = 2.0", 'spacing = 2.0\nprocess = "/etc/passwd"')(copy)
    code, out, err = run(capfd, "run", str(copy / "job.toml"), "--dry-run")
    assert code == 2 and out == ""
    assert err.splitlines() == [
        f"mrfpos: error: {copy / 'job.toml'}: polishing.process: /etc/passwd leaves the "
        f"folder {copy} (pass --allow-outside to allow it)"
    ]
    _edit('process = "/etc/passwd"', 'process = "default:rate_drift=x"')(copy)
    code, _, err = run(capfd, "run", str(copy / "job.toml"), "--dry-run")
    assert code == 2 and "polishing.process" in err and len(err.splitlines()) == 1


def test_missing_job_file_and_an_out_that_is_a_file(tmp_path, copy, capsys):
    code, _, err = run(capsys, "run", str(tmp_path / "none.toml"))
    assert code == 2 and "no such job file" in err and len(err.strip().splitlines()) == 1
    (tmp_path / "afile").write_text("")
    code, _, err = run(capsys, "run", str(copy / "job.toml"), "--out", str(tmp_path / "afile"))
    assert code == 2 and "--out" in err and "not a folder" in err
