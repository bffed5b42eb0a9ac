"""The memory bound of every reader and option, under ``RLIMIT_AS`` in a child process
(tests/_memory.py): the worst input allowed completes within the documented bound, and
a just-too-large one is refused (an InputError) within a small one, before allocating.

docs/conventions.md, "Bounds", documents each bound. The worst cases that take more
than a few seconds (a program of the largest dwell map, the finest normal-error grid,
the largest NSGA-II run) run under ``make fuzz``.
"""

from __future__ import annotations

import io
import os
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

from mrfpos._io import npz_allowance
from mrfpos._limits import COUNTS
from mrfpos.geometry import normal_error
from mrfpos.machine.program import plan_program
from mrfpos.polishing.dwell import DwellMap, load_dwell_npz, save_dwell_npz
from mrfpos.polishing.trials import simulate_trials
from mrfpos.probe.localize import PaperSettings
from mrfpos.surface.io import read_surface
from mrfpos.vision.pipeline import read_image
from tests._npzfiles import write_npz

from ._fuzz import fuzz, memory_bound
from ._memory import MiB, in_child, needs_fork

pytestmark = [needs_fork, fuzz]  # make fuzz runs them all, make test the quick ones

heavy = pytest.mark.skipif(
    "MRFPOS_FUZZ_EXAMPLES" not in os.environ, reason="a worst case of seconds: make fuzz"
)

#: What a refusal may use: the check runs before anything the size of the input.
SMALL = 64 * MiB
#: Documented bounds of the options' worst cases (docs/conventions.md).
PROGRAM_BOUND = 1024 * MiB
NORMAL_ERROR_BOUND = 1024 * MiB
NSGA_BOUND = 256 * MiB


def _zero_member(name: str, shape: tuple[int, ...]) -> tuple[str, bytes, int, int]:
    """A deflated .npy member of float64 zeros (each 4 MiB deflated once, repeated)."""
    hdr = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        hdr, {"descr": "<f8", "fortran_order": False, "shape": shape}
    )
    head, n = hdr.getvalue(), 8 * int(np.prod(shape))
    chunk = bytes(1 << 22)
    k, rest = divmod(n, len(chunk))
    comp = zlib.compressobj(9, zlib.DEFLATED, -15)
    data = comp.compress(head) + comp.flush(zlib.Z_FULL_FLUSH)
    data += (comp.compress(chunk) + comp.flush(zlib.Z_FULL_FLUSH)) * k
    data += comp.compress(bytes(rest)) + comp.flush(zlib.Z_FINISH)
    crc = zlib.crc32(head)
    for _ in range(k):
        crc = zlib.crc32(chunk, crc)
    return name, data, zlib.crc32(bytes(rest), crc), len(head) + n


def _largest_map(tmp_path: Path, extra_rows: int = 0) -> Path:
    """The largest map a small .npz may hold: its inflated heights and their float64
    copy within the allowance of any file, :func:`npz_allowance` (0), with
    ``extra_rows`` more rows (beyond it)."""
    cols = 1000
    rows = (npz_allowance(0) - 4096) // (16 * cols)
    return write_npz(
        tmp_path / "map.npz",
        [_zero_member("height_nm.npy", (rows + extra_rows, cols))],
        {"dx_mm": np.array(0.5)},
    )


def test_largest_npz_map_within_the_reader_bound(tmp_path):
    path = _largest_map(tmp_path)
    outcome = in_child(read_surface, path, bound=memory_bound(path.stat().st_size))
    assert outcome == ("ok", ""), outcome


def test_npz_map_beyond_the_allowance_refused_before_inflating(tmp_path):
    path = _largest_map(tmp_path, extra_rows=5000)
    kind, detail = in_child(read_surface, path, bound=SMALL)
    assert kind == "input" and "compression bomb" in detail, (kind, detail)


def test_largest_dwell_map_read_within_the_reader_bound(tmp_path):
    n = COUNTS["dwell_points"].high  # 2**18 = 512 × 512
    x, y = np.arange(512) * 0.1, np.arange(n // 512) * 0.1
    path = save_dwell_npz(tmp_path / "d.npz", DwellMap(x, y, np.ones((y.size, x.size))))
    assert in_child(load_dwell_npz, path, bound=memory_bound(path.stat().st_size)) == ("ok", "")
    big = tmp_path / "big.npz"
    np.savez(big, x_mm=np.arange(513) * 0.1, y_mm=y, dwell_s=np.ones((y.size, 513)))
    kind, detail = in_child(load_dwell_npz, big, bound=SMALL)
    assert kind == "input" and "elements, more than the 262144" in detail, detail


def _png(path: Path, width: int, height: int, *, rgba16: bool = False) -> Path:
    """A PNG of zeros (8-bit grey, or 16-bit RGBA), deflated row by row (a few MB for a
    gigapixel)."""
    comp = zlib.compressobj(9)
    row = b"\x00" + bytes(width * (8 if rgba16 else 1))
    data = b"".join(comp.compress(row) for _ in range(height)) + comp.flush()

    def chunk(kind: bytes, payload: bytes) -> bytes:
        crc = zlib.crc32(kind + payload) & 0xFFFFFFFF
        return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", crc)

    depth, colour = (16, 6) if rgba16 else (8, 0)
    ihdr = struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, 0)
    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", data) + chunk(b"IEND", b"")
    path.write_bytes(png)
    return path


def test_image_pixels_bounded_before_decoding(tmp_path):
    """A 12000² PNG (144 Mpx, 0.5 MB) is refused from its header within 64 MiB; an 8-bit
    one at the bound (8192 × 4096) decodes within 64 MiB + 2 B a pixel."""
    bomb = _png(tmp_path / "bomb.png", 12000, 12000)
    kind, detail = in_child(read_image, bomb, "px", bound=SMALL)
    assert kind == "input" and "pixels we read" in detail, (kind, detail)
    over = _png(tmp_path / "over.png", 8192, 4097)
    kind, detail = in_child(read_image, over, "px", bound=SMALL)
    assert kind == "input" and "more than the 33554432 pixels" in detail, (kind, detail)
    worst = _png(tmp_path / "worst.png", 8192, 4096)
    kind, detail = in_child(read_image, worst, "px", bound=64 * MiB + 2 * 8192 * 4096)
    assert kind == "ok", detail


@heavy
def test_largest_16_bit_rgba_image_within_its_bound(tmp_path):
    """The worst frame allowed: 2²⁵ pixels of 16-bit RGBA, decoded and turned grey within
    64 MiB + 16 B a pixel (docs/conventions.md: ≤ 0.6 GB)."""
    worst = _png(tmp_path / "rgba.png", 8192, 4096, rgba16=True)
    kind, detail = in_child(read_image, worst, "px", bound=64 * MiB + 16 * 8192 * 4096)
    assert kind == "ok", detail


def test_counts_refused_before_allocating():
    """Each count one beyond its bound is refused within 64 MiB, before anything its
    size is allocated (simulate_trials of 10⁹ trials needed 44.7 GiB before)."""
    x = np.arange(0.0, 5.0, 0.5)
    dwell = DwellMap(x, x, np.ones((10, 10)))
    top = COUNTS["trials"].high
    cases = [
        lambda: simulate_trials(None, np.zeros(6), trials=top + 1),  # type: ignore[arg-type]
        lambda: PaperSettings(pop_size=COUNTS["population"].high + 1),
        lambda: plan_program(dwell, "flat", np.zeros(6), subdivide=10**6),
        lambda: normal_error("sphere", [0.01, 0, 0, 0, 0, 0], grid_mm=0.01),
    ]
    for fn in cases:
        kind, detail = in_child(fn, bound=SMALL)
        assert kind == "input", (kind, detail)


def _program_of_largest_map() -> None:
    n = COUNTS["dwell_points"].high
    x, y = np.arange(512) * 0.1, np.arange(n // 512) * 0.1
    p = plan_program(DwellMap(x, y, np.ones((y.size, x.size))), "flat", np.zeros(6))
    p.to_gcode()


@heavy
def test_program_of_the_largest_dwell_map_within_its_bound():
    outcome = in_child(_program_of_largest_map, bound=PROGRAM_BOUND, timeout_s=300)
    assert outcome == ("ok", ""), outcome


def _program_of_most_moves() -> None:
    side = 22  # (22² + 2·22) × 990 ≈ 5.2e5 moves ≤ 2**19
    x = np.arange(side) * 1.0
    p = plan_program(DwellMap(x, x, np.ones((side, side))), "flat", np.zeros(6), subdivide=990)
    assert p.n_points > 470_000
    p.to_gcode()


@heavy
def test_program_of_the_most_moves_within_its_bound():
    outcome = in_child(_program_of_most_moves, bound=PROGRAM_BOUND, timeout_s=300)
    assert outcome == ("ok", ""), outcome


@heavy
def test_finest_normal_error_grid_within_its_bound():
    """0.0705 mm over the sphere's 100 mm: 1419² ≈ 2.01e6 points ≤ 2**21."""
    fn = lambda: normal_error("sphere", [0.01, 0, 0, 0, 0, 0], grid_mm=0.0705)  # noqa: E731
    outcome = in_child(fn, bound=NORMAL_ERROR_BOUND, timeout_s=300)
    assert outcome == ("ok", ""), outcome


@heavy
def test_largest_nsga_population_within_its_bound():
    from mrfpos.geometry import load_workpiece
    from mrfpos.probe.localize import locate
    from mrfpos.probe.plan import plan_probe

    wp = load_workpiece("sphere")
    plan = plan_probe(wp, 9)
    vision = {"x": 0.0, "y": 0.0, "c": 0.0, "std": [0.00123, 0.00123, 0.00167]}
    top = COUNTS["population"].high

    def run() -> None:
        settings = PaperSettings(pop_size=top, n_gen=5)
        r = plan.tip_radius_mm
        locate(wp, plan.centres_m, tip_radius=r, method="paper", vision=vision, paper=settings)

    outcome = in_child(run, bound=NSGA_BOUND, timeout_s=300)
    assert outcome == ("ok", ""), outcome
