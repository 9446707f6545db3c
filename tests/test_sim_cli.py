"""floorloop sim as a person starts it: endpoints printed as JSON, a robot answering on one of them,
a clean stop on SIGINT."""
import json
import signal
import subprocess
import sys

from floorloop.cells.description import DEFAULT_CELL, load_cell
from floorloop.protocol import Sender, decode_frame
from floorloop.protocol.messages import Ping, Pong
from floorloop.protocol.transport import UdpTransport
from floorloop.sim_bridge.cli import main as sim_main
from floorloop.sim_bridge.emulated_secrets import sim_robot_key


def test_sim_prints_endpoints_answers_and_stops_cleanly(tmp_path, free_tcp_port):
    cell_text = DEFAULT_CELL.read_text()
    port = free_tcp_port
    cell_file = tmp_path / "testcell.toml"
    cell_file.write_text(cell_text.replace('zenoh_listen = ["tcp/127.0.0.1:7447"]',
                                           f'zenoh_listen = ["tcp/127.0.0.1:{port}"]'))
    process = subprocess.Popen([sys.executable, "-m", "floorloop.tools.cli", "sim", str(cell_file), "--json", "--no-cameras",
                                "--ports", "any"], stdout=subprocess.PIPE, text=True)
    try:
        endpoints = json.loads(process.stdout.readline())
        assert set(endpoints["robots"]) == {"0", "1", "2"}
        host, _, udp_port = endpoints["robots"]["1"].rpartition(":")
        key = sim_robot_key(load_cell(cell_file), 1)
        with UdpTransport(remote=(host, int(udp_port))) as link:
            link.send(Sender(1, key, link_id=1).encode(Ping(nonce=9)))
            reply = decode_frame(link.receive(5.0), key).message
        assert isinstance(reply, Pong) and reply.nonce == 9
    finally:
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=20) == 0


def test_sim_refuses_to_listen_beyond_loopback_without_tls(capsys):
    """--listen replaces the cell's endpoints under the cell file's rules: without [zenoh] tls a
    listen endpoint off loopback is refused before any session opens."""
    assert sim_main([str(DEFAULT_CELL), "--no-cameras", "--no-manipulator", "--listen", "tcp/0.0.0.0:7447"]) == 2
    error = capsys.readouterr().err
    print(error.strip())
    assert "not on loopback" in error and "tls" in error
