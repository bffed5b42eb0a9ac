"""Running a reader or an option in a child process whose address space is capped.

``tracemalloc`` sees only Python's allocations, not those of HDF5, OpenCV, zlib or
numpy's C code; ``RLIMIT_AS`` caps them all. :func:`in_child` forks, caps the child's
address space at its current size plus the bound, runs the function and reports how it
ended: ``"ok"``, ``"input"`` (an InputError: refused), ``"memory"`` (MemoryError, or a
C library killed for want of memory) or ``"error"``.
"""

from __future__ import annotations

import os
import pickle
import resource
import select
import signal
import time
from collections.abc import Callable
from typing import Any

import pytest

from mrfpos.errors import InputError

MiB = 2**20

needs_fork = pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork and RLIMIT_AS")


def _address_space() -> int:
    with open("/proc/self/statm") as fp:
        return int(fp.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")


def in_child(
    fn: Callable[..., Any], *args: Any, bound: int, timeout_s: float = 120.0
) -> tuple[str, str]:
    """``fn(*args)`` in a forked child with ``bound`` bytes of address space beyond what
    it inherited; returns (outcome, detail)."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child
        code = 0
        try:
            os.close(r)
            limit = _address_space() + int(bound)
            resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
            try:
                fn(*args)
                out = ("ok", "")
            except InputError as exc:
                out = ("input", str(exc))
            except MemoryError:
                out = ("memory", "MemoryError")
            except BaseException as exc:
                out = ("error", f"{type(exc).__name__}: {str(exc)[:200]}")
            os.write(w, pickle.dumps(out))
        except BaseException:
            code = 1
        finally:
            os._exit(code)
    os.close(w)
    data = b""
    deadline = time.monotonic() + timeout_s
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                os.kill(pid, signal.SIGKILL)
                return "timeout", f"more than {timeout_s} s"
            if select.select([r], [], [], left)[0]:
                chunk = os.read(r, 1 << 16)
                if not chunk:
                    break
                data += chunk
    finally:
        os.close(r)
        _, status = os.waitpid(pid, 0)
    if not data:  # killed (e.g. a C library's abort on a failed allocation)
        return "memory", f"child ended with status {status}"
    return pickle.loads(data)
