"""The camera interface against the real SDKs: pypylon's emulation, Harvesters with the
``genicam`` wheel's simulated producer, and frames from a folder."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from mrfpos.errors import InputError
from mrfpos.workflow.camera import CameraFault, open_camera, parse_spec


def _png(path, image):
    assert cv2.imwrite(str(path), image)
    return path


def test_pylon_emulation_grabs_the_file_exactly_and_follows_it(tmp_path):
    pytest.importorskip("pypylon")
    rng = np.random.default_rng(7)
    img = rng.integers(0, 256, (600, 800), dtype=np.uint8)
    frame_png = _png(tmp_path / "frame.png", img)
    with open_camera(f"pylon-emu:{frame_png}", 1500.0, 2.0) as cam:
        f = cam.grab(timeout_s=2.0)
        assert f.size == (800, 600)
        assert np.array_equal(f.image, img)
        assert f.exposure_us == pytest.approx(1500.0)
        assert f.gain_db == pytest.approx(2.0, abs=0.05)
        assert f.model and f.serial  # the emulation's serial from its device info
        # the file rewritten (the sim's next frame): the next grab is the new one
        img2 = 255 - img
        _png(frame_png, img2)
        assert np.array_equal(cam.grab(timeout_s=2.0).image, img2)
    # settings set again on every open: a second open grabs the file again, exactly
    with open_camera(f"pylon-emu:{frame_png}", 800.0) as cam:
        assert np.array_equal(cam.grab().image, img2)


def test_pylon_emulation_refuses_a_file_it_would_crop(tmp_path):
    pytest.importorskip("pypylon")
    big = _png(tmp_path / "big.png", np.zeros((16, 4100), np.uint8))
    with pytest.raises(InputError, match="at most 4096 × 4096"):
        open_camera(f"pylon-emu:{big}", 1000.0)


def test_genicam_simulated_producer_through_harvesters():
    pytest.importorskip("harvesters")
    from mrfpos.workflow.camera.genicam import simulated_producer

    cti = simulated_producer()
    if cti is None:
        pytest.skip("the genicam wheel has no simulated producer here")
    with open_camera(f"genicam:{cti}", 1000.0) as cam:
        f = cam.grab(timeout_s=3.0)
        assert f.size == (400, 400) and f.image.dtype == np.uint8
        assert f.model == "Viky" and f.serial == "0"
        assert f.image.std() > 0  # a test pattern, not a blank
    with open_camera(f"genicam:{cti}:VikyTL_DEV_blue", 1000.0) as cam:
        assert cam.serial == "2"
    with pytest.raises(CameraFault, match="no device 'nope'"):
        open_camera(f"genicam:{cti}:nope", 1000.0)


def test_files_camera_reads_the_shot_by_name(tmp_path):
    img = (np.arange(64 * 80) % 253).astype(np.uint8).reshape(64, 80)
    _png(tmp_path / "edge_px.png", img)
    with open_camera(f"files:{tmp_path}", 100.0) as cam:
        assert np.array_equal(cam.grab(name="edge_px.png").image, img)
        with pytest.raises(CameraFault, match="no frame"):
            cam.grab(name="edge_nx.png")


@pytest.mark.parametrize(
    "spec, msg",
    [
        ("webcam:0", "expected pylon"),
        ("pylon-emu:", "needs a path"),
        ("files:", "needs a path"),
    ],
)
def test_bad_camera_specs_are_input_errors(spec, msg):
    with pytest.raises(InputError, match=msg):
        parse_spec(spec)


def test_missing_files_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        open_camera(f"pylon-emu:{tmp_path / 'none.png'}", 100.0)
    with pytest.raises(InputError, match="no such folder"):
        open_camera(f"files:{tmp_path / 'none'}", 100.0)
    with pytest.raises(InputError, match="exposure"):
        open_camera(f"files:{tmp_path}", 0.0)
