"""An emulated robot's ArduinoOTA endpoint (protocol/espota.py): the UDP invitation with its MD5
challenge, then the TCP transfer to the host with the robot's acknowledgements. A finished, checked
image waits in `staged` until the world writes it to the robot's flash and reboots the robot into it.

It keeps the ESP8266 core's states (libraries/ArduinoOTA: idle, waiting for the authentication, update
to run): the invitation and the password are answered as they arrive (the core does it in its UDP
receive callback), a wrong password with "Authentication Failed"; the update itself (the "OK", the
image's size check, the transfer) runs in handle(), which the board (firmware/esp8266/main.cpp) does
not call while the wheels turn. So a moving robot leaves an authenticated host without an answer, and
runs the update once it stands; by then that host has given up and the connection back fails. A robot
that runs no application (in its loader, or an image that did not boot) answers nothing.
"""
from __future__ import annotations

import hashlib
import logging
import secrets
import selectors
import socket
import threading
from collections.abc import Callable

from floorloop.protocol import espota

log = logging.getLogger(__name__)
TRANSFER_TIMEOUT_S = 10.0
MAX_IMAGE_BYTES = 1_044_464  # the 4m2m layout's sketch area: what the robot has room for
HANDLE_PERIOD_S = 0.02  # how often the emulated boards call ArduinoOTA.handle() (the real one: every loop)


class OtaServer:
    """silent(): the robot runs no application, or its wheels turn; silent(moving=False): the first only."""

    IDLE, WAIT_AUTH, RUN_UPDATE = "idle", "wait auth", "run update"

    def __init__(self, address: tuple[str, int], password: str, silent: Callable[..., bool]):
        self.password, self.silent = password, silent
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(address)
        except OSError:  # robots sharing a host and no `ota` port in the cell: any free port
            log.info("OTA port %s:%d taken; serving OTA on a free port", *address)
            self.sock.bind((address[0], 0))
        self.address = self.sock.getsockname()
        self.sock.setblocking(False)
        self.staged: bytes | None = None
        self.refused = 0
        self.state = self.IDLE
        self._nonce: str | None = None
        self._invitation: tuple[tuple[str, int], int, int, str] | None = None  # peer, host port, size, md5

    def serve(self) -> None:
        """Answers the datagram waiting (OtaEndpoints calls it when one is)."""
        try:
            data, peer = self.sock.recvfrom(512)
        except OSError:
            return
        if self.silent(moving=False) or self.staged is not None:
            return  # no application runs to answer (or it is about to reboot into a new image)
        try:
            self._datagram(data, peer)
        except (ValueError, UnicodeDecodeError):
            self.refused += 1
            self.state = self.IDLE

    def _datagram(self, data: bytes, peer: tuple[str, int]) -> None:
        if self.state == self.WAIT_AUTH:
            self.state = self.IDLE
            parts = data.decode("ascii").split()
            if len(parts) != 3 or parts[0] != str(espota.COMMAND_AUTH):
                return  # the core drops back to idle on anything but an authentication
            if parts[2] != espota.auth_response(self.password, self._nonce, parts[1]):
                self.refused += 1
                self.sock.sendto(b"Authentication Failed", peer)
                return
            self.state = self.RUN_UPDATE
            return
        if self.state != self.IDLE:
            return  # an update waits for handle(): the core takes no new invitation
        command, port, size, md5 = espota.parse_invitation(data)
        if command != espota.COMMAND_FLASH:
            self.refused += 1
            return
        self._invitation = (peer, port, size, md5)
        if not self.password:
            self.state = self.RUN_UPDATE
            return
        self._nonce = secrets.token_hex(16)
        self.sock.sendto(f"AUTH {self._nonce}".encode(), peer)
        self.state = self.WAIT_AUTH

    def handle(self) -> None:
        """The board's loop calls ArduinoOTA.handle() only while the wheels stand: an authenticated
        update runs then (its size checked, "OK", the transfer in its own thread)."""
        if self.state != self.RUN_UPDATE or self.silent():
            return
        self.state = self.IDLE
        peer, port, size, md5 = self._invitation
        if size > MAX_IMAGE_BYTES:
            self.sock.sendto(b"ERR: Not Enough Space", peer)  # the core's Update.begin() refuses it
            return
        self.sock.sendto(b"OK", peer)
        threading.Thread(target=self._transfer, args=(peer[0], port, size, md5), daemon=True).start()

    def _transfer(self, host: str, port: int, size: int, md5: str) -> None:
        image = bytearray()
        try:
            with socket.create_connection((host, port), timeout=TRANSFER_TIMEOUT_S) as connection:
                while len(image) < size:
                    chunk = connection.recv(espota.CHUNK_SIZE)
                    if not chunk:
                        raise ConnectionError("the host closed the transfer early")
                    image += chunk
                    connection.sendall(str(len(chunk)).encode())
                if hashlib.md5(image).hexdigest() != md5:
                    connection.sendall(b"E: MD5 mismatch")
                    return
                self.staged = bytes(image)
                connection.sendall(b"OK")
        except OSError as error:
            log.warning("OTA transfer from %s:%d failed: %s", host, port, error)

    def close(self) -> None:
        self.sock.close()


class OtaEndpoints:
    """Every robot's OTA endpoint of a world, served by one thread (the transfers run in their own)."""

    def __init__(self):
        self._selector = selectors.DefaultSelector()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="ota", daemon=True)
        self._started = False

    def add(self, address: tuple[str, int], password: str, silent: Callable[[], bool]) -> OtaServer:
        server = OtaServer(address, password, silent)
        self._selector.register(server.sock, selectors.EVENT_READ, server)
        if not self._started:
            self._started = True
            self._thread.start()
        return server

    def _serve(self) -> None:
        while not self._stop.is_set():
            for key, _ in self._selector.select(HANDLE_PERIOD_S):
                key.data.serve()
            for key in list(self._selector.get_map().values()):
                key.data.handle()

    def close(self) -> None:
        self._stop.set()
        if self._started:
            self._thread.join(timeout=2)
        for key in list(self._selector.get_map().values()):
            key.data.close()
        self._selector.close()
