"""Over-the-air updates of a cell's robots (the Arduino core's espota protocol, protocol/espota.py):
one robot, or a fleet rollout: a canary first, then the rest in parallel, a bounded number at a time;
each robot must come back (IDENTITY over the robot protocol) reporting the image's version within a
timeout, else the rollout stops and says which robot and why."""
from __future__ import annotations

import hashlib
import secrets
import socket
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

from floorloop.host.drivers.robot import RobotDriver, RobotDriverError
from floorloop.protocol import espota
from floorloop.protocol.firmware_image import Version, format_version

INVITATION_TIMEOUT_S = 10.0  # espota's
TRANSFER_TIMEOUT_S = 30.0


class OtaError(RuntimeError):
    """An update was refused, failed, or the robot did not come back with the new version."""


@dataclass(frozen=True)
class OtaTarget:
    robot_id: int
    ota_address: tuple[str, int]
    udp_address: tuple[str, int]
    key: bytes


Progress = Callable[[int, int, int], None]  # robot id, bytes sent, image size


def send_image(target: OtaTarget, image: bytes, progress: Progress | None = None) -> None:
    """The espota exchange: invitation, MD5 challenge, TCP transfer; raises OtaError."""
    listener = socket.create_server(("127.0.0.1" if target.ota_address[0].startswith("127.") else "0.0.0.0", 0))
    listener.settimeout(TRANSFER_TIMEOUT_S)
    with listener, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
        udp.settimeout(INVITATION_TIMEOUT_S)
        udp.sendto(espota.invitation(listener.getsockname()[1], image), target.ota_address)
        answer = _answer(udp, target, "the OTA invitation (is it on, in the cell's Wi-Fi, running its firmware?)")
        if answer.startswith("AUTH"):
            cnonce = hashlib.md5(secrets.token_bytes(16)).hexdigest()
            response = espota.auth_response(espota.ota_password(target.key), answer.split()[1], cnonce)
            udp.sendto(f"{espota.COMMAND_AUTH} {cnonce} {response}\n".encode(), target.ota_address)
            # The robot checks the password at once, but runs the update only while its wheels stand.
            answer = _answer(udp, target, "the OTA authentication (is it moving? OTA is refused while the wheels turn)")
            if answer.startswith("Authentication Failed"):
                raise OtaError(f"robot {target.robot_id} refused the OTA password ({answer}): "
                               "is the secrets file's key the one the robot was provisioned with?")
        if answer != "OK":
            raise OtaError(f"robot {target.robot_id} refused the update: {answer}")
        try:
            connection, _ = listener.accept()
        except TimeoutError:
            raise OtaError(f"robot {target.robot_id} accepted but never connected back for the image") from None
        with connection:
            connection.settimeout(TRANSFER_TIMEOUT_S)
            sent, replies = 0, b""  # the robot's per-chunk counts, then OK or an error (they may coalesce)
            try:
                while sent < len(image):
                    chunk = image[sent:sent + espota.CHUNK_SIZE]
                    connection.sendall(chunk)
                    replies += connection.recv(32)
                    sent += len(chunk)
                    if progress:
                        progress(target.robot_id, sent, len(image))
                while not replies.rstrip(b"0123456789"):
                    data = connection.recv(32)
                    if not data:
                        break
                    replies += data
            except OSError as error:
                raise OtaError(f"robot {target.robot_id}: the transfer broke off after {sent} bytes: {error}") from None
            result = replies.lstrip(b"0123456789")
            if not result.startswith(b"OK"):
                raise OtaError(f"robot {target.robot_id} did not take the image: {result.decode(errors='replace')!r}")


def _answer(udp: socket.socket, target: OtaTarget, what: str) -> str:
    try:
        return udp.recvfrom(64)[0].decode("ascii", "replace").strip()
    except TimeoutError:
        raise OtaError(f"robot {target.robot_id} at {target.ota_address[0]}:{target.ota_address[1]} did not answer "
                       f"{what} within {INVITATION_TIMEOUT_S:.0f} s") from None


def wait_for_version(target: OtaTarget, version: Version, timeout_s: float) -> None:
    """Until the robot answers DISCOVER with version; OtaError after timeout_s."""
    deadline = time.monotonic() + timeout_s
    seen = "no answer"
    # Not `with driver`: entering it connects at once, and a robot still rebooting would raise there
    # instead of being asked again until the deadline.
    driver = RobotDriver.over_udp(target.robot_id, target.key, target.udp_address)
    try:
        while time.monotonic() < deadline:
            try:
                identity = driver.connect(timeout_s=min(2.0, max(0.1, deadline - time.monotonic())))
            except RobotDriverError as error:
                seen = str(error)
                continue
            running = (identity.firmware_major, identity.firmware_minor, identity.firmware_patch)
            if running == tuple(version):
                return
            seen = f"it runs {format_version(running)}"
            time.sleep(0.2)
    finally:
        driver.close()
    raise OtaError(f"robot {target.robot_id} did not come back with {format_version(version)} within "
                   f"{timeout_s:.0f} s ({seen})")


def update(target: OtaTarget, image: bytes, version: Version, timeout_s: float, progress: Progress | None = None) -> None:
    send_image(target, image, progress)
    wait_for_version(target, version, timeout_s)


def rollout(targets: list[OtaTarget], image: bytes, version: Version, parallel: int = 3, timeout_s: float = 30.0,
            progress: Progress | None = None) -> list[int]:
    """Canary (the first target), then the rest, parallel at a time; stops at the first failure (robots
    already started finish). Returns the ids updated; raises OtaError naming the robot and why."""
    if not targets:
        return []
    try:
        update(targets[0], image, version, timeout_s, progress)
    except OtaError as error:
        raise OtaError(f"rollout stopped at the canary: {error} (updated: none)") from None
    done, failures, lock = [targets[0].robot_id], [], threading.Lock()

    def one(target: OtaTarget) -> None:
        if failures:
            return  # the rollout has stopped
        try:
            update(target, image, version, timeout_s, progress)
        except OtaError as error:
            with lock:
                failures.append(error)
            return
        with lock:
            done.append(target.robot_id)

    with ThreadPoolExecutor(max(1, parallel)) as pool:
        list(pool.map(one, targets[1:]))
    if failures:
        raise OtaError(f"rollout stopped: {failures[0]} (updated: {sorted(done) or 'none'})")
    return sorted(done)
