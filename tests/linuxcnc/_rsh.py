"""A minimal linuxcncrsh client for the sim-machine tests (the controller as a set-up reaches
it: TCP, LinuxCNC's own text protocol), independent of mrfpos's controller module."""

from __future__ import annotations

import socket
import time


class Rsh:
    """One linuxcncrsh session: hello, enable, replies without echo."""

    def __init__(self, port: int = 5007, *, timeout: float = 60.0):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=timeout)
        self.file = self.sock.makefile("rw", newline="")
        assert self.send("hello EMC mrfpos-test 1.0").startswith("HELLO ACK")
        self.send("set echo off")  # echoed once, then set commands answer nothing
        self.send("set enable EMCTOO", reply=False)
        self.send("set set_wait done", reply=False)  # a set returns when it is done

    def send(self, line: str, *, reply: bool = True) -> str:
        self.file.write(line + "\r\n")
        self.file.flush()
        return self.file.readline().strip() if reply else ""

    def get(self, what: str) -> str:
        return self.send(f"get {what}")

    def mdi(self, *lines: str, timeout: float = 60.0) -> None:
        """MDI lines, each waited for (the machine idle again)."""
        self.send("set mode mdi", reply=False)
        for line in lines:
            self.send(f"set mdi {line}", reply=False)
            self.wait_idle(timeout)

    def run(self, path: str, timeout: float = 120.0) -> None:
        """Open and run a program in auto mode, until the interpreter is idle."""
        self.send("set mode auto", reply=False)
        self.send(f"set open {path}", reply=False)
        self.send("set run", reply=False)
        time.sleep(0.3)
        self.wait_idle(timeout)

    def wait_idle(self, timeout: float) -> None:
        t0 = time.monotonic()
        time.sleep(0.05)
        while "IDLE" not in self.get("program_status").upper():
            if time.monotonic() - t0 > timeout:
                raise TimeoutError("linuxcncrsh: the program did not end")
            time.sleep(0.02)

    def wait_ready(self, timeout_s: float = 5.0) -> bool:
        """M66 on the camera's ready line (digital input 0): True when it rose in time."""
        self.mdi(f"M66 P0 L3 Q{timeout_s:g}", "(DEBUG,ready=#5399)")
        return self.get("operator_display").split("ready=")[-1].strip().startswith("1")

    def position(self) -> list[float]:
        return [float(v) for v in self.get("abs_act_pos").split()[1:]]

    def close(self) -> None:
        try:
            self.send("quit", reply=False)
        finally:
            self.sock.close()

    def __enter__(self) -> Rsh:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
