"""Hostile-input suites' harness: a device in a process of its own, and the checks after each attack
group (process alive, no thread died and no trace on stderr, a normal client answered, threads and
file descriptors back to their level). A device writes nothing on stderr unless something failed:
a logged exception, a thread that died.

A normal client must be answered at all, its own socket timeouts (5 s) being the bound; its answer
time is printed, not asserted: on a shared 2-core machine a scheduler stall can exceed any small
bound (a 135 ms answer failed a 100 ms assertion under load). Issue 12's 100 ms bar is measured by
`python -m floorloop.sim_bridge.server_bench` (make bench), against the idle answer of the same run."""
from __future__ import annotations

import json
import os
import socket
import struct
import subprocess
import sys
import threading
import time
from typing import Callable

from waiting import wait_for


class DeviceProcess:
    """Runs `code` (which starts the devices, prints their endpoints as one JSON line, then waits
    for its stdin to close) in a Python process of its own, and watches its stderr."""

    def __init__(self, code: str):
        self.process = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True)
        self._stderr: list[str] = []
        threading.Thread(target=lambda: self._stderr.extend(self.process.stderr), daemon=True).start()
        line = self.process.stdout.readline()
        if not line:
            self.process.wait(timeout=10)
            raise RuntimeError(f"the device process did not start: {self.stderr}")
        self.endpoints = json.loads(line)
        self.baseline: tuple[int, int] | None = None

    @property
    def stderr(self) -> str:
        return "".join(self._stderr)

    def threads(self) -> int:
        return len(os.listdir(f"/proc/{self.process.pid}/task"))

    def fds(self) -> int:
        return len(os.listdir(f"/proc/{self.process.pid}/fd"))

    def settle(self, probe: Callable[[], None]) -> None:
        """Takes the thread and descriptor levels an idle device returns to after a probe."""
        probe()
        self.baseline = wait_for(lambda: self._steady(), what="the device steady", timeout_s=5.0)

    def _steady(self) -> tuple[int, int] | None:
        first = (self.threads(), self.fds())
        time.sleep(0.05)
        return first if (self.threads(), self.fds()) == first else None

    def check(self, group: str, probe: Callable[[], None]) -> float:
        """After an attack group: the checks above; returns the probe's answer time (s)."""
        assert self.process.poll() is None, f"{group}: the device process ended: {self.stderr}"
        assert not self.stderr.strip(), f"{group}: the device wrote on stderr (a trace, a dead thread):\n{self.stderr}"
        took = answered(probe, group)
        threads, fds = self.baseline
        wait_for(lambda: self.threads() <= threads and self.fds() <= fds, timeout_s=10.0,
                 what=f"{group}: threads {self.threads()} and fds {self.fds()} back to {threads} and {fds}")
        return took

    def close(self) -> None:
        self.process.stdin.close()
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self.process.stdout.close()


def answered(probe: Callable[[], None], group: str) -> float:
    """Runs a normal client (it raises unless answered); prints and returns its answer time (s)."""
    started = time.perf_counter()
    try:
        probe()
    except (OSError, AssertionError) as failure:
        raise AssertionError(f"{group}: a normal client was not answered: {failure!r}") from failure
    took = time.perf_counter() - started
    print(f"{group}: a normal client answered in {took * 1000:.1f} ms")
    return took


def read_until_closed(connection: socket.socket, timeout_s: float = 5.0) -> bytes:
    """Everything the peer sends until it closes (or resets) the connection."""
    connection.settimeout(timeout_s)
    data = b""
    try:
        while chunk := connection.recv(1 << 16):
            data += chunk
    except ConnectionResetError:
        pass
    return data


def mbap(pdu: bytes, transaction: int = 1, unit: int = 1, protocol: int = 0, length: int | None = None) -> bytes:
    """A Modbus TCP frame (length: the header's, if it should lie)."""
    return struct.pack(">HHHB", transaction, protocol, len(pdu) + 1 if length is None else length, unit) + pdu


def read_frame(connection: socket.socket) -> tuple[int, bytes] | None:
    """(transaction id, PDU) of the next answer, or None if the server closed the connection."""
    header = _exactly(connection, 7)
    if header is None:
        return None
    transaction, _, length, _ = struct.unpack(">HHHB", header)
    return transaction, _exactly(connection, length - 1)


def _exactly(connection: socket.socket, size: int) -> bytes | None:
    data = b""
    while len(data) < size:
        try:
            chunk = connection.recv(size - len(data))
        except ConnectionResetError:
            return None
        if not chunk:
            return None
        data += chunk
    return data


SYN_RETRANSMIT_S = 1.0  # Linux's first SYN retransmit: a connect that overflowed the listen backlog


def connect_at_once(address, count: int, first_bytes: int = 1,
                    timeout_s: float = 5.0) -> tuple[list[float], list[float], list[bytes]]:
    """count clients connecting at the same moment, each reading until first_bytes arrived or the
    server closed: (seconds each took to connect, to connect and be answered, what each read). The
    connect is the kernel's handshake, not the server's scheduling: one of SYN_RETRANSMIT_S or more
    is a SYN dropped by a full backlog."""
    connected: list[float] = [0.0] * count
    took: list[float] = [0.0] * count
    answers: list[bytes] = [b""] * count
    start = threading.Barrier(count)

    def client(index: int) -> None:
        start.wait()
        began = time.perf_counter()
        with socket.create_connection(address, timeout=timeout_s) as connection:
            connected[index] = time.perf_counter() - began
            data = b""
            try:
                while len(data) < first_bytes and (chunk := connection.recv(4096)):
                    data += chunk
            except ConnectionResetError:
                pass
        took[index], answers[index] = time.perf_counter() - began, data
    threads = [threading.Thread(target=client, args=(i,)) for i in range(count)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return connected, took, answers


def trickle_until_closed(address, first: bytes, byte: bytes = b"x", interval_s: float = 0.25,
                         limit_s: float = 15.0) -> float:
    """A slowloris client: sends first, then one byte every interval_s; the seconds until the
    server closed the connection (AssertionError if it has not within limit_s)."""
    with socket.create_connection(address, timeout=limit_s) as connection:
        began = time.monotonic()
        connection.sendall(first)
        connection.settimeout(interval_s)
        while time.monotonic() - began < limit_s:
            try:
                if connection.recv(4096) == b"":
                    return time.monotonic() - began
            except socket.timeout:
                pass
            except ConnectionResetError:
                return time.monotonic() - began
            try:
                connection.sendall(byte)
            except (BrokenPipeError, ConnectionResetError):
                return time.monotonic() - began
    raise AssertionError(f"{address}: a trickling client was not cut off within {limit_s:g} s")
