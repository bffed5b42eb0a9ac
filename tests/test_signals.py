"""Signals during a set of outputs (``run``, ``demo``): no temporary folder is left behind.

A real child process, a real signal: SIGTERM, SIGHUP and SIGINT unwind the write and
remove the run's ``.<out>.XXXXXXXX.tmp``; SIGKILL cannot be caught, so the next run into
the same folder removes what the killed one left (and never a folder a live run holds).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from mrfpos._io import output_folder, remove_stale_outputs

pytestmark = pytest.mark.skipif(os.name != "posix", reason="POSIX signals and flock")

# A command on the real command line (mrfpos.cli.main) that writes a set of outputs and
# waits inside it, as `run` does while it renders its figures.
CHILD = textwrap.dedent(
    """
    import sys, time
    import typer
    from mrfpos._io import output_folder
    from mrfpos.cli import app, main

    @app.command("slow-write")
    def slow_write(out: str) -> None:
        with output_folder(out) as tmp:
            (tmp / "program.nc").write_text("G0 X0\\n")
            print("READY", flush=True)
            time.sleep(60)
            (tmp / "summary.json").write_text("{}")

    sys.exit(main(["slow-write", sys.argv[1]]))
    """
)


def _src() -> str:
    import mrfpos

    return str(Path(mrfpos.__file__).resolve().parents[1])


def _start(tmp_path: Path, out: Path) -> subprocess.Popen[str]:
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    env = dict(os.environ, PYTHONPATH=_src())
    proc = subprocess.Popen(
        [sys.executable, str(script), str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert line.strip() == "READY", proc.stderr.read() if proc.stderr else line
    return proc


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(".out."))


@pytest.mark.parametrize(
    ("sig", "status"),
    [(signal.SIGTERM, 143), (signal.SIGINT, 130), (signal.SIGHUP, 129)],
)
def test_a_signal_removes_the_runs_temporary_folder(tmp_path, sig, status):
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text('{"run": "earlier"}')  # an earlier run's set
    proc = _start(tmp_path, out)
    assert len(_leftovers(tmp_path)) == 1  # the run's .out.XXXXXXXX.tmp
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == status, err
    lines = err.strip().splitlines()
    if sig == signal.SIGINT:  # the command line's Ctrl-C: exit 130, no traceback
        assert len(lines) <= 1 and "Traceback" not in err, err
    else:
        assert lines == [f"mrfpos: interrupted (signal {int(sig)})"]
    assert _leftovers(tmp_path) == []
    assert (out / "summary.json").read_text() == '{"run": "earlier"}'  # untouched
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]


def test_the_next_run_removes_what_a_killed_run_left(tmp_path):
    out = tmp_path / "out"
    proc = _start(tmp_path, out)
    proc.kill()  # SIGKILL: nothing can run
    proc.communicate(timeout=30)
    stale = _leftovers(tmp_path)
    assert len(stale) == 1 and stale[0].endswith(".tmp")
    assert (tmp_path / stale[0] / "program.nc").is_file()  # the partial set
    with output_folder(out) as tmp:
        (tmp / "summary.json").write_text("{}")
    assert _leftovers(tmp_path) == []
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]


def test_a_folder_a_live_run_holds_is_left_alone(tmp_path):
    out = tmp_path / "out"
    proc = _start(tmp_path, out)
    try:
        live = _leftovers(tmp_path)
        assert remove_stale_outputs(out) == []
        with output_folder(out) as tmp:
            (tmp / "summary.json").write_text("{}")
        assert _leftovers(tmp_path) == live  # still there: its run is alive
    finally:
        proc.kill()
        proc.communicate(timeout=30)
    assert [p.name for p in remove_stale_outputs(out)] == live


def test_a_set_moved_aside_by_a_killed_run_is_put_back(tmp_path):
    # killed between the two renames: the earlier set in .out.XXXXXXXX.old/set, no out/
    out = tmp_path / "out"
    aside = tmp_path / ".out.abcd1234.old" / "set"
    aside.mkdir(parents=True)
    (aside / "summary.json").write_text('{"run": "earlier"}')
    removed = remove_stale_outputs(out)
    assert [p.name for p in removed] == [".out.abcd1234.old"]
    assert (out / "summary.json").read_text() == '{"run": "earlier"}'
    assert _leftovers(tmp_path) == []
    # a name that only looks alike (another output folder's, a user's file) is kept
    (tmp_path / ".out.x.tmp").mkdir()
    (tmp_path / ".outer.abcd1234.tmp").mkdir()
    assert remove_stale_outputs(out) == []
    assert (tmp_path / ".out.x.tmp").is_dir() and (tmp_path / ".outer.abcd1234.tmp").is_dir()
