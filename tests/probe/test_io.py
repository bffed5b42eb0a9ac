"""Probe CSV and vision JSON: strict reading, one-line errors naming file and row."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrfpos import InputError
from mrfpos.probe.io import read_probe_csv, write_probe_csv
from mrfpos.probe.records import read_vision


def test_round_trip_and_extra_columns(tmp_path):
    p = tmp_path / "p.csv"
    p.write_text("id,x,y,z,note\n1,1.5,2,3,a\n2,4,5,6,b\n")
    pts, app = read_probe_csv(p)
    np.testing.assert_allclose(pts, [[1.5, 2, 3], [4, 5, 6]])
    assert app is None
    q = write_probe_csv(tmp_path / "q.csv", pts, [[0, 0, -2], [0, 0, -1]])
    pts2, app2 = read_probe_csv(q)
    np.testing.assert_allclose(pts2, pts)
    np.testing.assert_allclose(app2, [[0, 0, -1], [0, 0, -1]])


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "empty"),
        ("x,y\n1,2\n", "column 'z'"),
        ("x,y,z,i\n1,2,3,4\n", "i,j,k"),
        ("x,y,z\n1,2,abc\n", "row 2, column 'z'"),
        ("x,y,z\n1,2,3\n1,nan,3\n", "row 3, column 'y'"),
        ("x,y,z\n1,2\n", "row 2: missing column 'z'"),
        ("x,y,z\n", "no probe points"),
        ("x,y,z,i,j,k\n1,2,3,0,0,0\n", "zero"),
    ],
)
def test_bad_csv(tmp_path, text, match):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(InputError, match=match) as exc:
        read_probe_csv(p)
    assert "bad.csv" in str(exc.value)


def test_missing_files(tmp_path):
    with pytest.raises(InputError, match="no such probe file"):
        read_probe_csv(tmp_path / "nope.csv")
    with pytest.raises(InputError, match="no such vision file"):
        read_vision(tmp_path / "nope.json")


def test_vision_json(tmp_path):
    p = tmp_path / "v.json"
    p.write_text(json.dumps({"x": 1, "y": 2, "c": 0.5, "std": [0.001, 0.001, 0.002], "extra": 1}))
    v = read_vision(p)  # an extra key is allowed
    assert (v.x, v.y, v.c, v.std) == (1.0, 2.0, 0.5, (0.001, 0.001, 0.002))
    p.write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        read_vision(p)
    p.write_text(json.dumps({"x": 1, "y": 2, "c": 0.5, "std": [0.001, 0.001]}))
    with pytest.raises(InputError, match=r"v\.json: std"):
        read_vision(p)


finite = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)


@settings(max_examples=30, deadline=None)
@given(
    pts=st.lists(st.tuples(finite, finite, finite), min_size=1, max_size=12),
    with_dir=st.booleans(),
)
def test_csv_round_trip_property(tmp_path_factory, pts, with_dir):
    P = np.array(pts, dtype=float)
    A = np.tile([0.0, 0.6, -0.8], (P.shape[0], 1)) if with_dir else None
    path = write_probe_csv(tmp_path_factory.mktemp("csv") / "p.csv", P, A)
    P2, A2 = read_probe_csv(path)
    np.testing.assert_allclose(P2, P, atol=1e-9)
    if with_dir:
        np.testing.assert_allclose(A2, A, atol=1e-9)
    else:
        assert A2 is None
