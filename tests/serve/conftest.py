"""The operator page on a recorded database: a jobs folder, a machine file, the page served by
uvicorn in a thread on a free loopback port, and a set-up process that replays recorded
set-ups (``replay_setup.py``)."""

from __future__ import annotations

import json
import socket
import sys
import threading
import time
import urllib.error
import urllib.request
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import pytest

from mrfpos.errors import InputError
from mrfpos.serve import ServeConfig, create_app
from mrfpos.workflow.records import SetupRecords

HERE = Path(__file__).resolve().parent
REPLAY = [sys.executable, str(HERE / "replay_setup.py")]
CONTROLLER = "linuxcnc://127.0.0.1:5007"


def _job(path: Path, name: str, scenario: str, pause: float, pose: str) -> None:
    path.write_text(
        f'name = "{name}"\nworkpiece = "flat"\n\n[setup]\nworkpiece = "flat"\n'
        f'nominal_pose = [{pose}]\nmachine = "machine.toml"\n'
        'calibration = "cal.json"\nstylus = "stylus.json"\n\n'
        f'[replay]\nscenario = "{scenario}"\npause = {pause}\n',
        encoding="utf-8",
    )


@dataclass
class FileController:
    """The offsets of a controller kept in a JSON file (the recorded tests' machine)."""

    path: Path

    def read(self) -> dict[str, float]:
        return json.loads(self.path.read_text(encoding="utf-8"))

    def apply(self, records: SetupRecords, setup_id: int, machine: Path) -> dict:
        """Write the located pose's x, y, z, c as x, y, z, r, as ``apply_offsets`` does."""
        rec = records.get(setup_id)
        before = self.read()
        recorded = {k: rec["offsets_before"]["work"][k] for k in before}
        if before != recorded:
            raise InputError(
                f"work offset changed since set-up #{setup_id} ({recorded} → {before}): not applied"
            )
        g = rec["pose"]
        self.path.write_text(
            json.dumps({"x": g[0], "y": g[1], "z": g[2], "r": g[5]}), encoding="utf-8"
        )
        back = self.read()
        records.update(setup_id, offsets_after={"work": {"index": 1, **back}})
        records.finish(
            setup_id, outcome="applied", reason=None, exit_code=0, seconds=rec["seconds"]
        )
        return {"before": before, "after": back}


@pytest.fixture
def site(tmp_path):
    """A jobs folder (located, refused, slow jobs; a calibration and a stylus), the machine
    file, the controller's offsets and the database path."""
    jobs = tmp_path / "jobs"
    jobs.mkdir()
    _job(jobs / "flat.toml", "flat-ok", "located", 0.02, "150, 100, 20, 0, 0, 0")
    _job(jobs / "flat-turned.toml", "flat-turned", "refused", 0.02, "150, 100, 20, 0, 0, 0")
    _job(jobs / "slow.toml", "flat-slow", "located", 0.4, "150, 100, 20, 0, 0, 0")
    (jobs / "cal.json").write_text("{}", encoding="utf-8")
    (jobs / "stylus.json").write_text("{}", encoding="utf-8")
    machine = tmp_path / "machine.toml"
    machine.write_text(f'[controller]\nurl = "{CONTROLLER}"\n', encoding="utf-8")
    offsets = FileController(tmp_path / "g54.json")
    offsets.path.write_text(json.dumps({"x": 0.0, "y": 0.0, "z": 0.0, "r": 0.0}), "utf-8")
    config = ServeConfig(
        db=tmp_path / "mrfpos.sqlite",
        machine=machine,
        jobs=jobs,
        out=tmp_path / "setups",
        setup_command=REPLAY,
        apply=offsets.apply,
    )
    return {"tmp": tmp_path, "jobs": jobs, "config": config, "controller": offsets}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Served:
    """A running page: its base URL and a small HTTP client."""

    def __init__(self, config: ServeConfig):
        import uvicorn

        self.port = _free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.app = create_app(config)
        cfg = uvicorn.Config(
            self.app,
            host="127.0.0.1",
            port=self.port,
            log_level="warning",
            timeout_graceful_shutdown=1,
        )
        self.server = uvicorn.Server(cfg)
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 20
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("the page did not start")
            time.sleep(0.02)

    def close(self) -> None:
        self.server.should_exit = True
        self.thread.join(10)

    def request(
        self,
        path: str,
        *,
        method: str = "GET",
        body: Any = None,
        headers: dict[str, str] | None = None,
        origin: bool = True,
    ) -> tuple[int, dict[str, str], bytes]:
        """(status, headers, body); POSTs send JSON with this page's Origin unless told."""
        h = dict(headers or {})
        data = None
        if method != "GET":
            data = json.dumps(body if body is not None else {}).encode()
            h.setdefault("Content-Type", "application/json")
            if origin:
                h.setdefault("Origin", self.base)
        req = urllib.request.Request(self.base + path, data=data, method=method, headers=h)
        opener = urllib.request.build_opener(_NoRedirect)
        try:
            with opener.open(req, timeout=30) as r:
                return r.status, {k.lower(): v for k, v in r.headers.items()}, r.read()
        except urllib.error.HTTPError as e:
            return e.code, {k.lower(): v for k, v in e.headers.items()}, e.read()

    def json(self, path: str, **kw: Any) -> tuple[int, Any]:
        status, _, body = self.request(path, **kw)
        return status, json.loads(body) if body else None


class _NoRedirect(urllib.request.HTTPRedirectHandler):
    def redirect_request(self, *args: Any, **kw: Any) -> None:
        return None


@pytest.fixture
def served(site):
    """The page of ``site`` on loopback."""
    s = Served(site["config"])
    try:
        yield s
    finally:
        s.close()


@pytest.fixture
def serve_with():
    """Serve a page with a changed config: ``serve_with(config, **changes)``."""
    running: list[Served] = []

    def start(config: ServeConfig, **changes: Any) -> Served:
        s = Served(replace(config, **changes))
        running.append(s)
        return s

    yield start
    for s in running:
        s.close()


def wait_outcome(served: Served, sid: int, timeout: float = 60.0) -> dict:
    """Poll the set-up until it is no longer running."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        status, d = served.json(f"/api/setups/{sid}")
        assert status == 200, d
        if d["outcome"] != "running" and not d["running"]:
            return d
        time.sleep(0.1)
    raise AssertionError(f"set-up #{sid} still running after {timeout} s")


from tests._browser import browser, page  # noqa: E402, F401  (fixtures)
