"""Zenoh, secured (issue 11): sessions listen on loopback unless the cell file says otherwise, and a
secured cell's zenoh (TLS with the cell's CA, user/password, access control) lets only the camera
publishers publish frames the host accepts and only the operator query the sim's control keys.
Loopback only, multicast scouting off; the certificates are made by the test (tests/zenoh_pki.py)."""
import ipaddress
import json
import os
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import zenoh
from zenoh_pki import Pki

from floorloop.cells import zenoh_keys
from floorloop.cells.description import DEFAULT_CELL, CellFileError, load_cell
from floorloop.cells.secrets_file import SecretsError, ZenohSecrets
from floorloop.cells.zenoh_config import zenoh_config
from floorloop.host.secrets import load_secrets
from floorloop.host.vision.camera_sources import ZenohCameraSource
from floorloop.protocol.camera_frames import CameraFrame, Encoding, encode_frame
from floorloop.sim_bridge.robots.world import World
from floorloop.sim_bridge.runner import SimRunner
from floorloop.tools.calibrate import frame_from_zenoh
from floorloop.tools.cell_session import zenoh_client

SECURED = """
[zenoh]
tls = true
mtls = true
usrpwd = true
access_control = true
camera_publishers = ["camera-1"]
operators = ["operator"]
"""


def listening_sockets() -> set[tuple[str, int]]:
    """The (address, port) pairs this process's TCP sockets listen on (from /proc: its socket inodes)."""
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    addresses = set()
    for table, size in (("/proc/net/tcp", 4), ("/proc/net/tcp6", 16)):
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A" and fields[9] in inodes:  # LISTEN
                raw_address, raw_port = fields[1].split(":")
                raw = bytes.fromhex(raw_address)
                # /proc prints each 32-bit word in host (little-endian) order
                packed = b"".join(raw[i:i + 4][::-1] for i in range(0, size, 4))
                addresses.add((str(ipaddress.ip_address(packed)), int(raw_port, 16)))
    return addresses


def test_sessions_listen_on_loopback_only(free_tcp_port):
    endpoint = f"tcp/127.0.0.1:{free_tcp_port}"
    before = listening_sockets()  # an earlier test's server in this process may still listen
    listener_config, client_config, local_config = (zenoh_config(listen=[endpoint]), zenoh_config(connect=[endpoint]),
                                                    zenoh_config())
    assert json.loads(listener_config.get_json("listen/endpoints")) == [endpoint]
    assert json.loads(client_config.get_json("mode")) == "client"  # the host, the tools, the manipulator process
    assert json.loads(client_config.get_json("listen/endpoints")) == []
    assert json.loads(local_config.get_json("listen/endpoints")) == []
    assert json.loads(local_config.get_json("scouting/multicast/enabled")) is False
    sessions = [zenoh.open(listener_config), zenoh.open(client_config), zenoh.open(local_config)]
    try:
        opened = listening_sockets() - before
        print("zenoh sessions listen on:", opened)
        assert opened == {("127.0.0.1", free_tcp_port)}  # the listener's endpoint, and nothing more
        assert all(ipaddress.ip_address(address).is_loopback for address, _ in listening_sockets())
    finally:
        for session in sessions:
            session.close()


@pytest.mark.parametrize("sim, zenoh_section, reason", [
    ('zenoh_listen = ["tcp/0.0.0.0:7447"]', "", "not on loopback"),
    ('zenoh_listen = ["tcp/192.168.1.10:7447"]', "", "not on loopback"),
    ('zenoh_listen = ["tcp/127.0.0.1:7447"]', SECURED, "not a tls/ endpoint"),
    ('zenoh_listen = ["tls/127.0.0.1:7447"]', "[zenoh]\ntls = false\nmtls = true\n", "mutual TLS needs tls"),
])
def test_the_cell_file_refuses_unsecured_zenoh_beyond_loopback(tmp_path, sim, zenoh_section, reason):
    path = tmp_path / "cell.toml"
    path.write_text(DEFAULT_CELL.read_text().replace('zenoh_listen = ["tcp/127.0.0.1:7447"]', sim) + zenoh_section)
    with pytest.raises(CellFileError, match=reason):
        load_cell(path)


def test_a_secured_session_without_its_secrets_is_refused(tmp_path):
    cell = secured_cell(tmp_path, "tls/127.0.0.1:7447")
    with pytest.raises(SecretsError, match="root_ca_certificate"):
        zenoh_config(connect=["tls/127.0.0.1:7447"], security=cell.zenoh, secrets=ZenohSecrets())


def secured_cell(folder: Path, endpoint: str):
    path = folder / "secured.toml"
    path.write_text(DEFAULT_CELL.read_text().replace('zenoh_listen = ["tcp/127.0.0.1:7447"]',
                                                     f'zenoh_listen = ["{endpoint}"]') + SECURED)
    return load_cell(path)


def frame(camera: str, frame_id: int) -> bytes:
    return encode_frame(CameraFrame(camera, frame_id, 0.0, np.full((8, 8), frame_id, np.uint8), Encoding.RAW_GRAY8))


def ask(session, key: str, payload: dict) -> list[dict]:
    return [json.loads(r.ok.payload.to_bytes()) for r in session.get(key, payload=json.dumps(payload), timeout=1.5)
            if r.ok is not None]


def battery_v(runner: SimRunner, robot_id: int) -> float:
    return next(r["battery_v"] for r in runner.control("truth", {})["robots"] if r["id"] == robot_id)


def test_only_cameras_publish_frames_and_only_the_operator_injects_faults(tmp_path, free_tcp_port):
    endpoint = f"tls/127.0.0.1:{free_tcp_port}"
    cell = secured_cell(tmp_path, endpoint)
    pki = Pki(tmp_path / "pki")
    users = {"sim": "sim-pw", "camera-1": "cam-pw", "operator": "op-pw", "viewer": "view-pw"}
    identities = {name: pki.secrets_file(name, name, password) for name, password in users.items() if name != "sim"}
    sim_secrets = load_secrets(pki.secrets_file("sim", "sim", users["sim"], users=users)).zenoh
    sim_session = zenoh.open(zenoh_config(cell.sim.zenoh_listen, security=cell.zenoh, secrets=sim_secrets))
    world = World(cell, ports="any")
    runner = SimRunner(world, cell.name, clock="lockstep", session=sim_session)
    host = zenoh_client(endpoint, cell, str(identities["operator"]))
    source = ZenohCameraSource(host, zenoh_keys.camera_frame(cell.name))
    sessions = [host]
    try:
        # Without the right credentials a session cannot even join: no certificate or user, a wrong
        # password, a certificate of another CA.
        outsider = Pki(tmp_path / "outsider", "some other CA")
        refused = {"no credentials": zenoh_config(connect=[endpoint]),
                   "wrong password": zenoh_config(connect=[endpoint], security=cell.zenoh, secrets=load_secrets(
                       pki.secrets_file("camera-1", "camera-1", "guessed", label="guess")).zenoh),
                   "another CA": zenoh_config(connect=[endpoint], security=cell.zenoh, secrets=load_secrets(
                       outsider.secrets_file("camera-1", "camera-1", users["camera-1"], ca=pki.ca)).zenoh)}
        with ThreadPoolExecutor(len(refused)) as pool:  # each refusal takes the client's connect timeout
            attempts = {what: pool.submit(zenoh.open, config) for what, config in refused.items()}
        for what, attempt in attempts.items():
            if attempt.exception() is None:
                sessions.append(attempt.result())
            assert isinstance(attempt.exception(), zenoh.ZError), f"{what}: joined the cell's zenoh"
            print(f"{what}: refused")

        joined = {name: zenoh_client(endpoint, cell, str(path)) for name, path in identities.items()}
        sessions += joined.values()
        time.sleep(0.5)  # the host's subscription reaches every session

        # Frames: only the camera publisher's reach the host.
        for frame_id, name in enumerate(("viewer", "operator", "camera-1"), start=1):
            joined[name].put(zenoh_keys.camera_frame(cell.name, "cam0"), frame(f"cam-by-{name}", frame_id))
        deadline = time.monotonic() + 3.0
        while "cam-by-camera-1" not in source.latest() and time.monotonic() < deadline:
            time.sleep(0.05)
        print("frames the host accepted:", sorted(source.latest()))
        assert set(source.latest()) == {"cam-by-camera-1"}

        # floorloop calibrate joins the secured cell with the cell file and its secrets, as the host does
        # (the camera keeps publishing: a subscriber sees only frames published after it joined).
        with ThreadPoolExecutor(1) as pool:
            taken = pool.submit(frame_from_zenoh, endpoint, "cam1", 5.0, cell, str(identities["operator"]))
            while not taken.done():
                joined["camera-1"].put(zenoh_keys.camera_frame(cell.name, "cam1"), frame("cam1", 7))
                time.sleep(0.05)
        assert taken.result().shape == (8, 8) and taken.result()[0, 0] == 7

        # Faults: only the operator's query reaches the control keys.
        before = battery_v(runner, 2)
        fault = {"kind": "battery", "robot_id": 2, "state_of_charge": 0.1}
        for name in ("viewer", "camera-1"):
            assert ask(joined[name], zenoh_keys.sim_control(cell.name, "fault"), fault) == []
            assert ask(joined[name], zenoh_keys.sim_control(cell.name, "truth"), {}) == []
        assert battery_v(runner, 2) == before, "a fault from a session that is not the operator's"
        assert ask(host, zenoh_keys.sim_control(cell.name, "fault"), fault) == [{"ok": True, "t_s": 0.0}]
        assert battery_v(runner, 2) == pytest.approx(6.24, abs=0.01)
        print(f"robot 2's battery: {before:.2f} V, after the operator's fault {battery_v(runner, 2):.2f} V")
    finally:
        source.close()
        for session in sessions:
            session.close()
        world.close()
        sim_session.close()
