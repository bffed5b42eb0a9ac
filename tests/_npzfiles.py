"""Hand-built .npz files: members whose headers claim what their bytes are (the bombs of
the readers' memory-bound tests)."""

from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path

import numpy as np


def write_npz(path: Path, members: list[tuple], arrays: dict[str, np.ndarray]) -> Path:
    """An .npz written byte by byte: the deflated ``members`` and stored ``arrays``."""
    entries = list(members)
    for key, v in arrays.items():
        b = io.BytesIO()
        np.save(b, v)
        entries.append((key + ".npy", b.getvalue(), zlib.crc32(b.getvalue()), None))
    body, central = bytearray(), bytearray()
    for name, data, crc, size in entries:
        method, usize = (8, size) if size is not None else (0, len(data))
        fields = struct.pack(
            "<HHHHHIIIHH", 20, 0, method, 0, 0, crc, len(data), usize, len(name), 0
        )
        offset = len(body)
        body += b"PK\x03\x04" + fields + name.encode() + data
        central += b"PK\x01\x02" + struct.pack("<H", 20) + fields
        central += struct.pack("<HHHII", 0, 0, 0, 0, offset) + name.encode()
    n = len(entries)
    end = struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, n, n, len(central), len(body), 0)
    path.write_bytes(bytes(body + central + end))
    return path
