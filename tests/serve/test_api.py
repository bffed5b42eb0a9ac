"""The page's JSON and CSV on a recorded database, the advice table, and ``mrfpos serve``
itself as a process."""

from __future__ import annotations

import csv
import datetime as dt
import io
import json
import os
import signal
import subprocess
import sys
import time
import urllib.request

import pytest

from mrfpos.cli import main
from mrfpos.serve.advice import RULES, advice
from mrfpos.workflow.records import SetupRecords

from . import _recorded as rec
from .conftest import CONTROLLER, _free_port


@pytest.fixture
def three(site):
    with SetupRecords(site["config"].db) as records:
        out = site["tmp"] / "setups"
        ids = [
            rec.replay(records, controller=CONTROLLER, out=out / "a"),
            rec.replay(
                records,
                controller=CONTROLLER,
                out=out / "b",
                scenario="refused",
                workpiece="sphere",
            ),
            rec.replay(records, controller=CONTROLLER, out=out / "c", scenario="failed"),
        ]
    return ids


def test_history_filters_and_csv(served, three):
    ok, refused, failed = three
    assert [r["id"] for r in served.json("/api/setups")[1]] == [failed, refused, ok]
    assert [r["id"] for r in served.json("/api/setups?workpiece=sphere")[1]] == [refused]
    assert [r["id"] for r in served.json("/api/setups?outcome=located,failed")[1]] == [failed, ok]
    today = dt.datetime.now(dt.UTC).date()
    tomorrow = (today + dt.timedelta(days=1)).isoformat()
    assert served.json(f"/api/setups?since={tomorrow}")[1] == []
    assert len(served.json(f"/api/setups?until={today.isoformat()}")[1]) == 3
    status, d = served.json("/api/setups?outcome=lost")
    assert status == 400 and "outcome" in d["error"]
    status, headers, body = served.request("/api/setups.csv?outcome=located")
    assert status == 200 and headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(body.decode())))
    assert len(rows) == 1
    r = rows[0]
    assert float(r["x_mm"]) == pytest.approx(rec.POSE[0], abs=1e-9)
    assert float(r["std_c"]) == pytest.approx(rec.STD[5], abs=1e-12)
    assert float(r["work_before_x"]) == 0.0 and r["outcome"] == "located"
    assert r["work_after_x"] == ""  # located, not applied: nothing written


def test_one_record_with_its_events_advice_and_apply_state(served, three):
    ok, refused, failed = three
    d = served.json(f"/api/setups/{ok}")[1]
    kinds = [e["kind"] for e in d["events"]]
    assert (
        kinds.count("frame") == 8 and kinds.count("points") == 9
    )  # capture + vision and kinds[-1] == "end"
    assert d["proposed"] == {"before": rec.BEFORE, "after": rec.AFTER}
    assert d["can_apply"] and d["report"] == "report.html" and d["advice"] is None
    d = served.json(f"/api/setups/{refused}")[1]
    assert not d["can_apply"] and d["proposed"] is None
    assert d["advice"]["docs"].startswith("docs/machine.md")
    d = served.json(f"/api/setups/{failed}")[1]
    assert [s["status"] for s in d["steps"]] == ["done", "done", "done", "failed"]
    assert "touch" in d["advice"]["do"]
    assert served.json("/api/setups/99")[0] == 400


def test_apply_writes_only_what_was_confirmed_and_only_over_the_recorded_before(
    site, served, three
):
    ok = three[0]
    ctl = site["controller"]
    for body in ({"offsets": rec.AFTER}, {"confirm": True, "offsets": {**rec.AFTER, "x": 1.0}}):
        status, _ = served.json(f"/api/setups/{ok}/apply", method="POST", body=body)
        assert status in (400, 409)
        assert ctl.read() == rec.BEFORE
    # the controller's offsets moved since the set-up measured them: nothing written
    moved = {**rec.BEFORE, "x": 0.5}
    ctl.path.write_text(json.dumps(moved), encoding="utf-8")
    status, d = served.json(
        f"/api/setups/{ok}/apply", method="POST", body={"confirm": True, "offsets": rec.AFTER}
    )
    assert status == 400 and "changed" in d["error"]
    assert ctl.read() == moved
    ctl.path.write_text(json.dumps(rec.BEFORE), encoding="utf-8")
    status, d = served.json(
        f"/api/setups/{ok}/apply", method="POST", body={"confirm": True, "offsets": rec.AFTER}
    )
    assert status == 200 and d["after"] == rec.AFTER
    assert ctl.read() == rec.AFTER
    after = served.json(f"/api/setups/{ok}")[1]
    assert after["outcome"] == "applied" and not after["can_apply"]
    status, _, body = served.request("/api/setups.csv?outcome=applied")
    (row,) = list(csv.DictReader(io.StringIO(body.decode())))
    assert float(row["work_after_r"]) == pytest.approx(rec.AFTER["r"], abs=1e-12)
    assert served.json(f"/api/setups/{ok}/apply", method="POST",
                       body={"confirm": True, "offsets": rec.AFTER})[0] == 409  # fmt: skip


def test_advice_names_what_to_do_for_each_kind_of_reason():
    assert advice(None) is None
    assert "re-clamp" in advice(rec.TURNED_REASON)["do"]
    assert "Home every axis" in advice("preflight: the machine is not homed")["do"]
    assert "G92.1" in advice("preflight: a G92 offset is active")["do"]
    assert "recalibrate" in advice("vision: shot agreement failed for edge_2")["do"]
    turned = "vision: shot frames/marker_1.png: no rectangular marker found (one grey class)"
    assert advice(turned)["do"].startswith("No marker where its shot looked")
    assert advice("something nobody foresaw")["docs"] == "docs/machine.md"
    assert all(r[1].endswith((".", ")")) and r[2].startswith("docs/") for r in RULES)


def test_the_serve_command_refuses_a_bind_beyond_loopback_without_a_token(tmp_path, capsys):
    assert main(["serve", "--db", str(tmp_path / "db.sqlite"), "--host", "0.0.0.0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mrfpos: error: --host 0.0.0.0") and "--token" in err
    assert main(["serve", "--machine", str(tmp_path / "none.toml")]) == 2


def test_the_serve_command_runs_the_page(tmp_path):
    port = _free_port()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "mrfpos.cli", "serve", "--db", str(tmp_path / "db.sqlite"),
         "--port", str(port)],
        stderr=subprocess.PIPE, env=env,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/info", timeout=5) as r:
                    info = json.load(r)
                break
            except OSError:
                assert proc.poll() is None and time.monotonic() < deadline
                time.sleep(0.2)
        assert info["can_start"] is False and info["machine"] is None
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    assert f"http://127.0.0.1:{port}/" in err.decode()


def test_the_jobs_and_the_inputs_a_start_may_name(site, served):
    (site["jobs"] / "part.toml").write_text('name = "not a job"\n', encoding="utf-8")
    jobs = served.json("/api/jobs")[1]
    assert {j["job"] for j in jobs} == {"flat.toml", "flat-turned.toml", "slow.toml"}
    flat = next(j for j in jobs if j["job"] == "flat.toml")
    assert flat["nominal_pose"] == [150, 100, 20, 0, 0, 0] and flat["workpiece"] == "flat"
    inputs = served.json("/api/inputs")[1]
    assert inputs["workpieces"] == ["flat", "sphere", "asphere-1", "part.toml"]
    assert inputs["files"] == ["cal.json", "stylus.json"]
    info = served.json("/api/info")[1]
    assert info["can_start"] and info["controller"] == CONTROLLER and info["busy"] is None
