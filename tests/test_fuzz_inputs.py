"""Every reader, fuzzed: mutated valid files give a result or one InputError, in time
and within the documented memory bound (see tests/_fuzz.py; ``make fuzz`` for more)."""

from __future__ import annotations

import functools
import io
import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mrfpos.geometry.workpiece import load_workpiece
from mrfpos.machine.gcode import read_gcode
from mrfpos.machine.stylus import read_stylus
from mrfpos.polishing.dwell import DwellMap, load_dwell_npz, save_dwell_npz
from mrfpos.polishing.removal import MAX_KERNEL_SAMPLES, load_removal
from mrfpos.probe.io import format_probe_csv, read_probe_csv
from mrfpos.probe.records import ProbeReading, read_located, read_probe, read_vision
from mrfpos.surface.io import read_surface, write_surface
from mrfpos.surface.map import SurfaceMap
from mrfpos.vision.calibration import fit_calibration, load_calibration, read_points_csv
from mrfpos.vision.pipeline import load_manifest
from mrfpos.workflow.job import load_job

from ._fuzz import FUZZ, NASTY, check_reader, fuzz, memory_bound, mutated, mutated_json
from .surface._metropro_builder import metropro_bytes

pytestmark = fuzz

REPO = Path(__file__).resolve().parents[1]

CALIBRATION = {
    "matrix": [[0.0048, 0.0, 0.01], [0.0, -0.0048, -0.02]],
    "image_center": [2735.5, 1823.5],
    "image_size": [5472, 3648],
    "rms_residual_mm": 0.0004,
    "coefficient_std": [[1e-7, 1e-7, 1e-4], [1e-7, None, 1e-4]],
    "n_points": 9,
    "max_residual_mm": 0.0007,
}
VISION = {"x": 0.012, "y": -0.034, "c": 0.21, "std": [0.0012, 0.0012, 0.002]}
LOCATED = {
    "pose": [0.01, -0.02, 0.003, 0.001, -0.002, 0.2],
    "std": [1e-3] * 6,
    "covariance": np.diag([1e-6] * 6).tolist(),
}
STYLUS = {
    "format": "mrfpos-stylus-1",
    "effective_radius_mm": 0.9996,
    "radius_std_mm": 1e-4,
    "nominal_radius_mm": 1.0,
    "pretravel_mm": 4e-4,
    "feed_mm_min": 25.0,
    "repeatability_mm": 2e-4,
    "centre_mm": [150.0, 20.0, 5.0],
    "centre_offset_mm": [0.0, 0.0, 0.0],
    "centre_std_mm": [1e-4, 1e-4, 1e-4],
    "sphere_diameter_mm": 25.0,
    "n_points": 13,
    "plan_id": "0123ABCD",
    "control": "linuxcnc",
}
#: The probe CSV of the sidecar's target (the sidecar holds its hash).
SIDECAR_CSV = format_probe_csv([[1.0, 2.0, 3.0], [4.0, 5.0, 6.5], [7.0, 8.0, 9.25]])


def _sidecar_seed() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        csv = Path(tmp) / "points.csv"
        csv.write_text(SIDECAR_CSV)
        reading = ProbeReading(read_probe_csv(csv)[0], tip_radius_mm=0.9996, plan_id="X")
        return json.loads(reading.write(csv)["sidecar"].read_text())


def _read_sidecar(path: Path) -> None:
    """The sidecar, read with its CSV (``read_probe``)."""
    csv = path.with_name("points.csv")
    csv.write_text(SIDECAR_CSV)
    read_probe(csv)


MANIFEST = {
    "calibration": "cal.json",
    "workpiece": "flat",
    "shots": [
        {"image": "px.png", "machine": [50.0, 0.0], "role": "edge", "side": "+x"},
        {"image": "nx.png", "machine": [-50.0, 0.0], "role": "edge", "side": "-x"},
        {"image": "py.png", "machine": [0.0, 50.0], "role": "edge", "side": "+y"},
        {"image": "ny.png", "machine": [0.0, -50.0], "role": "edge", "side": "-y"},
        {"image": "m1.png", "machine": [-30.0, 0.0], "role": "marker", "index": 1},
        {"image": "m2.png", "machine": [30.0, 0.0], "role": "marker", "index": 2},
    ],
}
JOB = """name = "fuzz-01"
workpiece = "flat"
outputs = "out"

[vision]
shots = "data/shots.json"
calibration = "data/cal.json"
sigma = 0.00123

[probe]
points = "data/probe.csv"
tip_radius = 1.5
sigma = 0.00245

[polishing]
dwell = "data/dwell.npz"

[machine]
max_feed = 4000.0
decimals = 6
preamble = ["G54", "G43.4 H1"]

[offsets]
controls = ["fanuc", "json"]
index = 2
"""
GCODE = """%
(MRFPOS FUZZ)
G21 G90 G94
G54
G00 X0. Y0. Z10. A0. B0.
G01 X1.5 Y0. Z0.01 A0.2 B-0.1 F1200.
G01 X3.0 Y0. Z0.02 F900.
G93 G01 X4.5 F20.
G94
M30
%
"""
REMOVAL_TOML = """[removal]
kind = "gaussian"
fwhm = 6.0
peak = 30.0
depth = 0.25
"""


def _write(folder: Path, name: str, data: bytes) -> Path:
    p = folder / name
    p.write_bytes(data)
    return p


@functools.lru_cache(maxsize=1)
def seeds() -> dict[str, bytes]:
    """One small valid file per reader, as bytes."""
    rng = np.random.default_rng(7)
    out: dict[str, bytes] = {}
    pts = rng.normal(size=(8, 3)) * [20, 20, 0.1]
    app = np.tile([0.0, 0.0, -1.0], (8, 1))
    out["probe.csv"] = format_probe_csv(pts, app).encode()
    uv = rng.uniform(500, 5000, size=(9, 2))
    lines = ["u,v,machine_x,machine_y,target_x,target_y"]
    for (u, v), (sx, sy) in zip(uv, rng.uniform(-5, 5, size=(9, 2)), strict=True):
        tx = 0.0048 * (u - 2735.5) + sx
        ty = -0.0048 * (v - 1823.5) + sy
        lines.append(f"{u:.3f},{v:.3f},{sx:.4f},{sy:.4f},{tx:.4f},{ty:.4f}")
    out["nine.csv"] = ("\n".join(lines) + "\n").encode()
    m = SurfaceMap(np.arange(20.0).reshape(4, 5) - 7, dx_mm=0.5, wavelength_nm=632.8)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        for suffix in (".datx", ".npz", ".csv", ".xyz"):
            out[f"map{suffix}"] = write_surface(m, d / f"m{suffix}").read_bytes()
        buf = io.BytesIO()  # an uncompressed npz: its .npy headers are in the clear
        np.savez(buf, height_nm=m.height_nm, dx_mm=np.array(0.5), origin_mm=np.zeros(2))
        out["plain.npz"] = buf.getvalue()
        dwell = DwellMap(np.arange(4.0), np.arange(3.0), np.ones((3, 4)))
        out["dwell.npz"] = save_dwell_npz(d / "d.npz", dwell).read_bytes()
    out["map.dat"] = metropro_bytes(np.arange(12).reshape(3, 4))
    out["cal.json"] = json.dumps(CALIBRATION).encode()
    out["vision.json"] = json.dumps(VISION).encode()
    out["located.json"] = json.dumps(LOCATED).encode()
    out["shots.json"] = json.dumps(MANIFEST).encode()
    out["sphere.toml"] = (REPO / "src/mrfpos/geometry/data/sphere.toml").read_bytes()
    out["job.toml"] = JOB.encode()
    out["program.nc"] = GCODE.encode()
    out["removal.toml"] = REMOVAL_TOML.encode()
    return out


def _fuzz_file(tmp_path: Path, name: str, data: bytes, read, **kw):  # type: ignore[no-untyped-def]
    return check_reader(read, _write(tmp_path, name, data), **kw)


# -- JSON ------------------------------------------------------------------------------
JSON_READERS = {
    "cal.json": (CALIBRATION, load_calibration),
    "vision.json": (VISION, read_vision),
    "located.json": (LOCATED, read_located),
    "shots.json": (MANIFEST, load_manifest),
    "stylus.json": (STYLUS, read_stylus),
    "points.csv.json": (_sidecar_seed(), _read_sidecar),
}


@pytest.mark.parametrize("name", sorted(JSON_READERS))
@FUZZ
@given(data=st.data())
def test_json_files(tmp_path, name, data):
    """Calibration, vision result, localization result, shots manifest, stylus
    calibration and the probe CSV's sidecar."""
    seed, read = JSON_READERS[name]
    _fuzz_file(tmp_path, name, data.draw(mutated_json(seed)), read)


# -- CSV -------------------------------------------------------------------------------
@FUZZ
@given(data=st.data())
def test_probe_csv(tmp_path, data):
    _fuzz_file(tmp_path, "probe.csv", data.draw(mutated(seeds()["probe.csv"])), read_probe_csv)


@FUZZ
@given(data=st.data())
def test_nine_point_csv(tmp_path, data):
    def read(p: Path) -> None:
        fit_calibration(read_points_csv(p))

    _fuzz_file(tmp_path, "nine.csv", data.draw(mutated(seeds()["nine.csv"])), read)


# -- TOML ------------------------------------------------------------------------------
@FUZZ
@given(data=st.data())
def test_workpiece_toml(tmp_path, data):
    text = data.draw(mutated(seeds()["sphere.toml"]))
    _fuzz_file(tmp_path, "part.toml", text, load_workpiece)


def _job_folder(tmp_path: Path) -> Path:
    d = tmp_path / "job"
    (d / "data").mkdir(parents=True, exist_ok=True)
    s = seeds()
    for name in ("probe.csv", "cal.json", "shots.json", "dwell.npz"):
        _write(d / "data", name, s[name])
    return d


@FUZZ
@given(data=st.data())
def test_job_toml(tmp_path, data):
    d = _job_folder(tmp_path)
    _fuzz_file(d, "job.toml", data.draw(mutated(seeds()["job.toml"])), load_job)


# -- removal specifications --------------------------------------------------------------
_KEYS = ["wheel", "height", "width", "peak", "depth", "flow", "fwhm", "rate_exponent", "skew"]
_VALUES = [t.decode("latin-1") for t in NASTY if len(t) < 500] + ["0.3", "6", "-2", "1e-9"]


@st.composite
def removal_specs(draw: st.DrawFn) -> str:
    head = draw(st.sampled_from(["mrf", "gaussian", "MRF", "gauss", "mrf:"]))
    items = draw(
        st.lists(
            st.tuples(st.sampled_from(_KEYS), st.sampled_from(_VALUES)), min_size=0, max_size=4
        )
    )
    body = ",".join(f"{k}={v}" for k, v in items)
    return f"{head}:{body}" if body and not head.endswith(":") else head + body


_KERNEL_BOUND = 64 * 2**20 + 12 * 8 * MAX_KERNEL_SAMPLES


@FUZZ
@given(spec=removal_specs())
def test_removal_spec(tmp_path, spec):
    def read(_p: Path) -> None:
        load_removal(spec).kernel(0.25, 1.0)

    check_reader(read, tmp_path / "none", bound=_KERNEL_BOUND)


@FUZZ
@given(data=st.data())
def test_removal_toml(tmp_path, data):
    def read(p: Path) -> None:
        load_removal(p).kernel(0.25, 1.0)

    text = data.draw(mutated(seeds()["removal.toml"]))
    _fuzz_file(tmp_path, "removal.toml", text, read, bound=_KERNEL_BOUND)


# -- G-code ----------------------------------------------------------------------------
@FUZZ
@given(data=st.data())
def test_gcode(tmp_path, data):
    _fuzz_file(tmp_path, "program.nc", data.draw(mutated(seeds()["program.nc"])), read_gcode)


# -- binary files ----------------------------------------------------------------------
@FUZZ
@given(data=st.data())
def test_dwell_npz(tmp_path, data):
    _fuzz_file(tmp_path, "dwell.npz", data.draw(mutated(seeds()["dwell.npz"])), load_dwell_npz)


@pytest.mark.parametrize("name", ["map.npz", "plain.npz", "map.dat", "map.datx"])
@FUZZ
@given(data=st.data())
def test_surface_binary(tmp_path, name, data):
    blob = data.draw(mutated(seeds()[name]))
    _fuzz_file(tmp_path, "fuzz" + Path(name).suffix, blob, read_surface)


@pytest.mark.parametrize("name", ["map.csv", "map.xyz"])
@FUZZ
@given(data=st.data())
def test_surface_text(tmp_path, name, data):
    def read(p: Path) -> None:
        read_surface(p, dx_mm=0.5) if p.suffix == ".csv" else read_surface(p)

    blob = data.draw(mutated(seeds()[name]))
    _fuzz_file(tmp_path, "fuzz" + Path(name).suffix, blob, read)


def test_the_bound_is_the_documented_one():
    assert memory_bound(0) == 64 * 2**20 and memory_bound(10) == 64 * 2**20 + 640
