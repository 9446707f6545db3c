"""The emulated robots' ArduinoOTA endpoint on its own (no world), against the host's espota side
(tools/ota.py): a flood of garbage and truncated datagrams is refused and leaves it serving; an image
larger than the sketch area gets the core's "ERR: Not Enough Space" after the authentication, which
the host reports as a refusal; a robot that runs no application answers nothing."""
import random
import socket
import time

import pytest
from waiting import wait_for

from floorloop.protocol import espota
from floorloop.protocol.firmware_image import make_image
from floorloop.sim_bridge.robots.ota_server import MAX_IMAGE_BYTES, OtaEndpoints
from floorloop.tools import ota
from floorloop.tools.ota import OtaError, OtaTarget, send_image

KEY = bytes(range(32))


@pytest.fixture
def endpoint():
    running = {"off": False}
    endpoints = OtaEndpoints()
    server = endpoints.add(("127.0.0.1", 0), espota.ota_password(KEY),
                           lambda moving=True: running["off"])
    yield server, running
    endpoints.close()


def target(server) -> OtaTarget:
    return OtaTarget(7, server.address, ("127.0.0.1", 9), KEY)  # udp_address: not used by send_image


def test_garbage_and_truncated_datagrams_are_refused_and_it_keeps_serving(endpoint):
    server, _ = endpoint
    image = make_image((0, 6, 0), 50_000)
    invitation = espota.invitation(40000, image)
    rng = random.Random(3)
    floods = [rng.randbytes(rng.randrange(0, 512)) for _ in range(1500)]
    floods += [invitation[:cut] for cut in range(len(invitation) - 1)]  # every truncation
    floods += [b"0 1 2 " + b"z" * 32 + b"\n", b"0 x 2 " + b"a" * 32, b"\xff" * 511, b"200 a b\n"]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
        for at, datagram in enumerate(floods):
            udp.sendto(datagram, server.address)
            if at % 100 == 99:
                time.sleep(0.05)  # paced below the socket buffer's size, so that the endpoint reads them all
    counts = [-1]

    def drained() -> bool:  # until no more arrive
        seen, counts[0] = counts[0], server.refused
        time.sleep(0.3)
        return seen == server.refused

    wait_for(drained, "the flood to be read", timeout_s=30.0)
    print(f"{len(floods)} bad datagrams sent, {server.refused} read and refused; then a real update")
    assert server.refused >= 0.9 * len(floods) and server.state == "idle" and server.staged is None
    send_image(target(server), image)
    wait_for(lambda: server.staged is not None, "the image to be staged", timeout_s=10.0)
    assert server.staged == image


def test_an_image_larger_than_the_sketch_area_is_refused_after_authentication(endpoint):
    server, _ = endpoint
    with pytest.raises(OtaError, match="robot 7 refused the update: ERR: Not Enough Space"):
        send_image(target(server), make_image((0, 6, 0), MAX_IMAGE_BYTES + 4096))
    assert server.staged is None and server.state == "idle"


def test_a_robot_running_no_application_answers_nothing(endpoint, monkeypatch):
    server, running = endpoint
    running["off"] = True  # in its ROM loader, or an image that did not boot
    monkeypatch.setattr(ota, "INVITATION_TIMEOUT_S", 0.5)
    with pytest.raises(OtaError, match="did not answer the OTA invitation"):
        send_image(target(server), make_image((0, 6, 0), 20_000))
    assert server.state == "idle"
